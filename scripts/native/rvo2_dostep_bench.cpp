// Native RVO2 reference for scripts/bench_crowd.py: times RVOSimulator::doStep on given states.
// Built at benchmark time against the libRVO that the pyrvo wheel ships (RVO2 2.0.3, release build).
// Input (stdin): "S N repeats" then S scenes of N lines "px py vx vy prefx prefy radius max_speed".
// Output: the median over `repeats` of the mean doStep time per scene, in microseconds.
#include <RVO/RVO.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <vector>

int main() {
  int scenes = 0, agents = 0, repeats = 0;
  std::cin >> scenes >> agents >> repeats;
  struct Agent { float px, py, vx, vy, gx, gy, r, s; };
  std::vector<std::vector<Agent>> data(scenes, std::vector<Agent>(agents));
  for (auto &scene : data)
    for (auto &a : scene) std::cin >> a.px >> a.py >> a.vx >> a.vy >> a.gx >> a.gy >> a.r >> a.s;
  std::vector<RVO::RVOSimulator *> sims;
  for (auto &scene : data) {
    auto *sim = new RVO::RVOSimulator();
    sim->setTimeStep(0.25F);
    for (auto &a : scene) {
      std::size_t id = sim->addAgent(RVO::Vector2(a.px, a.py), 10.0F, 10, 5.0F, 5.0F, a.r, a.s,
                                     RVO::Vector2(a.vx, a.vy));
      sim->setAgentPrefVelocity(id, RVO::Vector2(a.gx, a.gy));
    }
    sims.push_back(sim);
  }
  auto reset = [&](int k) {
    for (int i = 0; i < agents; ++i) {
      const Agent &a = data[k][i];
      sims[k]->setAgentPosition(i, RVO::Vector2(a.px, a.py));
      sims[k]->setAgentVelocity(i, RVO::Vector2(a.vx, a.vy));
    }
  };
  std::vector<double> step_us, reset_us;
  for (int rep = 0; rep < repeats; ++rep) {
    auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < scenes; ++k) { reset(k); sims[k]->doStep(); }
    auto t1 = std::chrono::steady_clock::now();
    for (int k = 0; k < scenes; ++k) reset(k);
    auto t2 = std::chrono::steady_clock::now();
    step_us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count() / scenes);
    reset_us.push_back(std::chrono::duration<double, std::micro>(t2 - t1).count() / scenes);
  }
  std::sort(step_us.begin(), step_us.end());
  std::sort(reset_us.begin(), reset_us.end());
  std::printf("%.6f\n", step_us[repeats / 2] - reset_us[repeats / 2]);
  for (auto *sim : sims) delete sim;
  return 0;
}
