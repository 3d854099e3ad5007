"""Benchmark offscreen video of closed-loop episodes: frames per second of wall clock, rendering, overlays and encoding.

    python scripts/bench_video.py --out results/viz/bench_video.json \
        --still results/viz/still.png --gif results/viz/episode.gif

One core: the process (and the ffmpeg encoder it starts, which inherits the affinity) is pinned to
one CPU, and Mesa's llvmpipe renders with one thread (LP_NUM_THREADS=1), so the numbers are what a
single core gives. Each configuration records one full episode of the ORCA policy in the twin
(circle crossing, 5 pedestrians, LiDAR perception so that scans, detections and tracks are drawn)
through ``twin.viz.video.VideoRecorder``; ``fps`` is frames written over the wall-clock time spent
in the recorder (rendering, overlays, handing frames to ffmpeg, and waiting for the encoder to
finish at the end); ``cpu_fps`` divides by the CPU time of the recorder plus ffmpeg's. Runs are
interleaved across configurations and repeated; medians are reported. The configuration without
overlays is the reference measured in the same run. Simulation time is not counted (it is the
loop's, see scripts/bench_validate.py), but reported as ``episode_wall_s``.
"""

from __future__ import annotations

import os

os.environ.setdefault("LP_NUM_THREADS", "1")  # before any GL context exists

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's twin and policies, not an installed copy's


class _CpuMeter:
    """Wraps a recorder's hooks to sum this process's CPU time spent in them."""

    def __init__(self, recorder):
        self.recorder, self.cpu_s = recorder, 0.0

    def _timed(self, name, arg):
        c0 = time.process_time()
        getattr(self.recorder, name)(arg)
        self.cpu_s += time.process_time() - c0

    def on_episode_start(self, start):
        self._timed("on_episode_start", start)

    def on_frame(self, frame):
        self._timed("on_frame", frame)

    def on_episode_end(self, record):
        self._timed("on_episode_end", record)

    def close(self):
        c0 = time.process_time()
        self.recorder.close()
        self.cpu_s += time.process_time() - c0


def run_one(config, loop_config, policy, world, path: Path, seed: int, episode: int) -> dict:
    from twin.loop import run_episode
    from twin.viz.video import VideoRecorder

    rec = VideoRecorder(path, config)
    meter = _CpuMeter(rec)
    child0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    record = run_episode(world, policy, loop_config, seed=seed, episode=episode, observers=[meter])
    meter.close()
    wall = time.perf_counter() - t0
    child1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    ffmpeg_cpu = (child1.ru_utime - child0.ru_utime) + (child1.ru_stime - child0.ru_stime)
    return {"frames": rec.frames, "video_wall_s": rec.render_s, "fps": rec.frames / rec.render_s,
            "recorder_cpu_s": meter.cpu_s, "ffmpeg_cpu_s": ffmpeg_cpu,
            "cpu_fps": rec.frames / max(meter.cpu_s + ffmpeg_cpu, 1e-9), "episode_wall_s": wall,
            "episode_sim_s": record.duration_s, "outcome": "success" if record.success else
            "collision" if record.collision else "timeout", "bytes": path.stat().st_size}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--perception", default="lidar", choices=["lidar", "ground-truth"])
    parser.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the last one allowed)")
    parser.add_argument("--still", type=Path, default=None, help="Also save a mid-episode frame (PNG) here.")
    parser.add_argument("--gif", type=Path, default=None, help="Also save a short GIF (320 px wide, 10 fps) here.")
    parser.add_argument("--keep", type=Path, default=None, help="Copy the top-down MP4 with overlays here.")
    args = parser.parse_args()

    from twin.paths import check_output_file

    for p, suffixes in ((args.out, (".json",)), (args.still, (".png",)), (args.gif, (".gif",)),
                        (args.keep, (".mp4",))):
        if p is not None:
            check_output_file(p, suffixes=suffixes)
    cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})

    import torch

    torch.set_num_threads(1)
    from policies.base import make_policy
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import machine_info
    from twin.latency import LatencyModel
    from twin.loop import LoopConfig, make_world
    from twin.viz.video import VideoConfig, select_backend

    backend = select_backend()
    loop_config = LoopConfig(scenario=ScenarioConfig(kind="circle", num_humans=5), perception=args.perception,
                             latency=LatencyModel.parse("zero"))
    policy = make_policy("orca")
    world = make_world(loop_config)
    size = {"width": args.width, "height": args.height}
    configs = {
        "top_overlays": VideoConfig(**size, camera="top", overlays=True),
        "chase_overlays": VideoConfig(**size, camera="chase", overlays=True),
        "top_plain": VideoConfig(**size, camera="top", overlays=False),
    }
    runs: dict[str, list[dict]] = {k: [] for k in configs}
    tmp = Path(tempfile.mkdtemp(prefix="bench_video_"))
    for r in range(args.repeats):
        for name, vc in configs.items():
            row = run_one(vc, loop_config, policy, world, tmp / f"{name}_{r}.mp4", seed=0, episode=0)
            runs[name].append(row)
            print(json.dumps({"config": name, "repeat": r, **{k: round(v, 3) if isinstance(v, float) else v
                                                                 for k, v in row.items()}}), flush=True)
    results = []
    for name, vc in configs.items():
        rows = runs[name]
        med = {k: statistics.median(r[k] for r in rows) for k in ("fps", "cpu_fps", "video_wall_s", "recorder_cpu_s",
                                                                 "ffmpeg_cpu_s", "episode_wall_s")}
        results.append({"name": name, "width": vc.width, "height": vc.height, "overlays": vc.overlays,
                        "camera": vc.camera, "lidar": vc.lidar if vc.overlays else "none", "every": vc.every,
                        "frames": rows[0]["frames"], **med, "fps_runs": [r["fps"] for r in rows],
                        "episode_sim_s": rows[0]["episode_sim_s"], "outcome": rows[0]["outcome"],
                        "mp4_bytes": rows[0]["bytes"]})
    payload = {
        "results": results, "repeats": args.repeats, "gl_backend": backend, "pinned_cpu": cpu,
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"), "perception": args.perception,
        "episode": {"policy": "orca", "scenario": "circle", "humans": 5, "seed": 0, "episode": 0},
        "encoder": {"codec": "libx264", "preset": VideoConfig().preset, "crf": VideoConfig().crf, "threads": 1},
        "goal_fps": 30.0, "machine": machine_info(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(json.dumps({r["name"]: round(r["fps"], 1) for r in results}))
    if args.still or args.gif or args.keep:
        import imageio.v3 as iio

        mp4 = tmp / "top_overlays_0.mp4"
        frames = iio.imread(mp4)
        if args.keep:
            args.keep.parent.mkdir(parents=True, exist_ok=True)
            args.keep.write_bytes(mp4.read_bytes())
        if args.still:
            args.still.parent.mkdir(parents=True, exist_ok=True)
            iio.imwrite(args.still, frames[int(len(frames) * 0.45)])
        if args.gif:
            from PIL import Image

            picked = frames[::2][: 10 * 8]  # 20 fps video -> 10 fps, at most 8 s
            small = [Image.fromarray(f).resize((320, 240), Image.BILINEAR) for f in picked]
            args.gif.parent.mkdir(parents=True, exist_ok=True)
            small[0].save(args.gif, save_all=True, append_images=small[1:], duration=100, loop=0, optimize=True)
    for p in tmp.iterdir():
        p.unlink()
    tmp.rmdir()
    if np.isnan([r["fps"] for r in results]).any():
        raise SystemExit("a configuration produced no frames")


if __name__ == "__main__":
    main()
