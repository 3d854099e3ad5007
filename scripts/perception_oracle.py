"""Upper bounds on the tracker's identity switches: ground-truth oracles for its identity decisions (diagnostic).

    python scripts/perception_oracle.py --out results/perception/oracle_bounds.json     # about 25 minutes

Replays the recorded scans of ``scripts/perception_replay.py`` (``record`` them first) through
``detect`` -> a ``Tracker`` -> ``PerceptionMetrics``, with ground truth allowed to make some of
the tracker's identity decisions. It answers "how far could a better re-identification, a better
motion model or hijack prevention take the switch rate, with this detector and this track life?"
before anyone builds one. Nothing here is a perception method: the oracles read the true
positions, so their numbers are bounds, never results.

Oracles (combine them with ``--mode reid,hijack``):

* ``predict``: the re-identification candidates' predicted states are the true current position
  and velocity of the pedestrian they last followed (a perfect motion model for hidden people);
  the tracker's own joint assignment still decides.
* ``reid``: the re-identification decision itself: a newly confirmed track takes the id its
  pedestrian last had (the metrics' last matched id) when that id is among the tracker's
  candidates (lost within ``relink_window_s``, or coasting for ``reid_coast_s``), else keeps its
  fresh id. Ids that are not candidates (expired, merged, or now following someone else) stay out
  of reach, as they are for the tracker.
* ``hijack``: a confirmed track coasting for ``reid_coast_s`` or more may not take a detection
  of a pedestrian other than the one it last followed (the pair is out of its gate, so the detection
  goes to another track or starts one).

``--window`` sets ``relink_window_s`` (the tracker's memory of lost tracks; 3 s by default), to
see how much a longer memory could give when the decisions are right.
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np
import typer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin, not an installed copy's
sys.path.insert(0, str(ROOT / "scripts"))

from perception_replay import QUALITY_KEYS, _path, replay_episode  # noqa: E402

import twin.perception.tracking as tracking  # noqa: E402
from twin.provenance import provenance, write_json  # noqa: E402

MODES = ("predict", "reid", "hijack")
MATCH_M = 0.5  # a track or detection belongs to the nearest pedestrian within this (the metrics' track gate)

app = typer.Typer(add_completion=False)


class OracleTracker(tracking.Tracker):
    """A Tracker whose identity decisions named in `modes` are made from ground truth (set by `truth` per scan)."""

    def __init__(self, config: tracking.TrackerConfig, modes: frozenset[str]):
        self.modes = modes
        self.gt_pos = np.zeros((0, 2))
        self.gt_vel = np.zeros((0, 2))
        self.last_id: dict[int, int] = {}
        super().__init__(config)

    def truth(self, gt_pos: np.ndarray, gt_vel: np.ndarray, last_id: dict[int, int]) -> None:
        self.gt_pos, self.gt_vel, self.last_id = gt_pos, gt_vel, dict(last_id)

    def pedestrian_at(self, pos: np.ndarray) -> int:
        d = np.linalg.norm(self.gt_pos - pos, axis=1)
        g = int(np.argmin(d)) if len(d) else -1
        return g if g >= 0 and d[g] < MATCH_M else -1

    def follower_of(self) -> dict[int, int]:
        """Track id -> the pedestrian it last followed."""
        return {tid: g for g, tid in self.last_id.items()}

    def _candidates(self, time_s, exclude=None):
        rows, xs, ps, ids = super()._candidates(time_s, exclude)
        if "predict" in self.modes:
            followed = self.follower_of()
            for b, tid in enumerate(ids):
                g = followed.get(tid)
                if g is not None:
                    xs[b, 0:2] = self.gt_pos[g]
                    xs[b, 2:4] = self.gt_vel[g]
        return rows, xs, ps, ids

    def _reid(self, new_rows, alive, time_s):
        if "reid" not in self.modes:
            return super()._reid(new_rows, alive, time_s)
        exclude = np.zeros(len(self._x), bool)
        exclude[new_rows] = True
        exclude |= ~alive
        rows, _, _, ids = self._candidates(time_s, exclude)
        n_live = int((rows >= 0).sum())
        taken_lost = []
        for i in new_rows:
            g = self.pedestrian_at(self._x[i, 0:2])
            want = self.last_id.get(g) if g >= 0 else None
            if want is None or want not in ids:
                continue
            b = ids.index(want)
            self._ids[i] = want
            ids[b] = -1
            if rows[b] >= 0:
                alive[rows[b]] = False  # the live candidate was this person's guess
            else:
                taken_lost.append(b - n_live)
        if taken_lost:
            self._lost = [e for k, e in enumerate(self._lost) if k not in taken_lost]


@contextmanager
def hijack_veto(get_tracker):
    """While active, a confirmed track coasting for ``reid_coast_s`` or more cannot be paired with a detection of
    a pedestrian other than the one it last followed: the tracker module's compiled gating is wrapped (such
    pairs get the out-of-gate cost, so the detection can go to another track or start one), then restored."""
    original = tracking._gate_kernel

    def gate(x, p, det_r, partial, x0, y0, c, s, var_full, var_partial, gate_chi2, gate_m2, big):
        z, cost, s_inv = original(x, p, det_r, partial, x0, y0, c, s, var_full, var_partial, gate_chi2, gate_m2, big)
        tr = get_tracker()
        followed = tr.follower_of()
        coast = tr._time - tr._last_hit
        for t in np.flatnonzero(tr._confirmed & (coast >= tr.config.reid_coast_s)):
            own = followed.get(int(tr._ids[t]), -2)
            for d in np.flatnonzero(cost[t] < big):
                if tr.pedestrian_at(z[d]) != own:
                    cost[t, d] = big
        return z, cost, s_inv

    tracking._gate_kernel = gate
    try:
        yield
    finally:
        tracking._gate_kernel = original


def run_cell(dir: Path, seeds: list[int], humans: int, episodes: int, modes: frozenset[str],
             config: tracking.TrackerConfig) -> dict:
    from twin.perception.metrics import PerceptionMetrics

    current: list[OracleTracker] = []

    def factory(cfg):
        current[:] = [OracleTracker(cfg, modes)]
        return current[0]

    parts = []
    with hijack_veto(lambda: current[0]) if "hijack" in modes else nullcontext():
        for s in seeds:
            for k in range(episodes):
                p = _path(dir, s, humans, k, "default")
                if p.exists():
                    parts.append(replay_episode(p, config, tracker_factory=factory,
                                                before_update=lambda t, gp, gv, m: t.truth(gp, gv, m._last_id)))
    if not parts:
        raise typer.BadParameter(f"no recordings for seeds {seeds}, {humans} pedestrians in {dir} "
                                 "(run scripts/perception_replay.py record first)")
    summ = PerceptionMetrics.combine(parts).summary()
    return {"modes": sorted(modes), "relink_window_s": config.relink_window_s, "humans": humans, "seeds": seeds,
            "episodes": len(parts), **{k: round(summ[k], 4) for k in QUALITY_KEYS},
            "switches": summ["counts"]["id_switches"], "track_s": round(summ["track_seconds"], 1)}


@app.command()
def main(out: Path = typer.Option(Path("results/perception/oracle_bounds.json")),
         dir: Path = typer.Option(Path("runs/replay")),
         humans: list[int] = typer.Option([10, 20]),
         mode: list[str] = typer.Option(["none", "predict", "reid", "reid,hijack"],
                                        help="Oracle sets to run: 'none' or a comma list of predict, reid, hijack."),
         window: list[float] = typer.Option([3.0, 30.0], help="relink_window_s values (each with every mode)."),
         seed_sets: list[str] = typer.Option(["1,2", "3"], help="Seed groups (comma lists): development, held out.")
         ) -> None:
    rows = []
    for m in mode:
        modes = frozenset() if m == "none" else frozenset(m.split(","))
        if bad := modes - set(MODES):
            raise typer.BadParameter(f"unknown oracle {sorted(bad)}; choose from {MODES}", param_hint="--mode")
        for w in window:
            for group in seed_sets:
                seeds = [int(s) for s in group.split(",")]
                for n in humans:
                    row = run_cell(dir, seeds, n, 8, modes, tracking.TrackerConfig(relink_window_s=w))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    write_json(out, {"rows": rows, "provenance": provenance()})
    print(f"wrote {out}")


if __name__ == "__main__":
    app()
