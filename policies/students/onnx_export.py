"""``student_flow`` as one ONNX graph run by ONNX Runtime (``make_policy("student_flow_onnx")``).

The graph is the whole action function up to the normalised goal-frame action (what
``StudentPolicy.act_normalised`` returns before ``to_velocity``): the frozen encoder on the state
tensors, the Gaussian prior, the Euler flow steps and the projection onto the action domain.

    inputs   robot (B, 6) float32, humans (B, H, 5) float32, mask (B, H) bool, noise (B, 2) float32
    output   action (B, 2) float32

B and H are dynamic. ``noise`` has the layout of ``StudentPolicy.noise_shape(B)``, so the same
noise gives the same action as the torch path (within float32 rounding; ``tests/policies/students/
test_onnx.py`` and ``scripts/check_onnx.py`` measure the difference).

The .onnx file is not shipped: it is exported on first use into a cache folder (default: under the
user's temp dir) named by the SHA-256 of the student's weights, the torch version and the opset, so
the graph can never drift from the checkpoint it was made from; a sidecar JSON records the file's
SHA-256, checked on every load (a truncated or edited file is re-exported).
"""

from __future__ import annotations

import getpass
import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from policies.students.policy import CHECKPOINTS, numpy_inputs

#: ONNX opset of the export (supported by onnxruntime >= 1.17).
OPSET = 17
INPUT_NAMES = ("robot", "humans", "mask", "noise")
OUTPUT_NAME = "action"


def default_cache_dir() -> Path:
    """``$CROWDTWIN_ONNX_CACHE`` or ``<tempdir>/crowdtwin-onnx-<user>``."""
    env = os.environ.get("CROWDTWIN_ONNX_CACHE")
    if env:
        return Path(env)
    try:
        user = getpass.getuser()
    except Exception:  # no user name (some containers): one shared folder is still correct, keys are hashes
        user = "user"
    return Path(tempfile.gettempdir()) / f"crowdtwin-onnx-{user}"


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export_student(model, path: str | os.PathLike, *, opset: int = OPSET) -> Path:
    """Write `model`'s (a ``student_flow`` ``Student``) action function as ONNX to `path` (atomically)."""
    import torch

    if model.config.kind != "student_flow":
        raise ValueError(f"only student_flow students are exported, got kind {model.config.kind!r}")

    class _ActionFunction(torch.nn.Module):
        def __init__(self, student) -> None:
            super().__init__()
            self.student = student

        def forward(self, robot, humans, mask, noise):
            from policies.nets import StateTensors

            return self.student.sample(StateTensors(robot=robot, humans=humans, mask=mask), noise)

    model = model.eval()
    model.refresh()
    fn = _ActionFunction(model).eval()
    # Example inputs: B=2, H=3 with a padded slot (the export traces the masked path).
    rng = np.random.default_rng(0)
    robot = torch.from_numpy(rng.standard_normal((2, 6)).astype(np.float32))
    humans = torch.from_numpy(rng.standard_normal((2, 3, 5)).astype(np.float32))
    mask = torch.tensor([[True, True, False], [True, True, True]])
    noise = torch.from_numpy(rng.standard_normal((2, 2)).astype(np.float32))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    # The torch.export-based exporter needs onnxscript (not a dependency); the TorchScript one is
    # deprecated but exact for this graph (checked against torch within 1e-5), so silence its warning.
    with torch.no_grad(), warnings.catch_warnings():  # no_grad: the flow-time table is a graph constant
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            fn, (robot, humans, mask, noise), str(tmp), input_names=list(INPUT_NAMES), output_names=[OUTPUT_NAME],
            dynamic_axes={"robot": {0: "batch"}, "humans": {0: "batch", 1: "humans"},
                          "mask": {0: "batch", 1: "humans"}, "noise": {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            opset_version=opset, dynamo=False)
    os.replace(tmp, path)
    return path


def cached_export(model, weights_sha256: str, *, cache_dir: str | os.PathLike | None = None) -> Path:
    """Path of the exported graph of `model` in the cache, exporting it when missing or corrupted."""
    import torch

    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = hashlib.sha256(f"{weights_sha256}|torch {torch.__version__}|opset {OPSET}|steps {model.config.steps}"
                         .encode()).hexdigest()[:20]
    onnx_path = folder / f"student_flow-{key}.onnx"
    sidecar = onnx_path.with_suffix(".json")
    if onnx_path.exists() and sidecar.exists():
        try:
            if json.loads(sidecar.read_text())["onnx_sha256"] == _file_sha256(onnx_path):
                return onnx_path
        except (ValueError, KeyError, OSError):
            pass  # unreadable sidecar: export again
    export_student(model, onnx_path)
    info = {"onnx_sha256": _file_sha256(onnx_path), "student_weights_sha256": weights_sha256,
            "torch": torch.__version__, "opset": OPSET, "steps": model.config.steps}
    from twin.provenance import atomic_write_text

    atomic_write_text(sidecar, json.dumps(info, indent=2) + "\n")
    return onnx_path


def make_session(onnx_path: str | os.PathLike, *, intra_op_threads: int = 1, inter_op_threads: int = 1):
    """An ONNX Runtime CPU session with the given thread counts (1 and 1: one core, as the latency bench)."""
    try:
        import onnxruntime as ort
    except ImportError as err:
        raise ImportError("student_flow_onnx needs onnxruntime: pip install 'crowdtwin[onnx]'") from err
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = intra_op_threads
    opts.inter_op_num_threads = inter_op_threads
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"])


class OnnxStudentPolicy:
    """``student_flow`` through ONNX Runtime: ``act(state, generator=..., noise=...)`` -> world-frame m/s (B, 2).

    Same contract, noise layout and NFE (4: prior + 3 flow steps) as ``make_policy("student_flow")``.
    """

    def __init__(self, student, session, *, name: str = "student_flow_onnx", metadata: dict | None = None,
                 onnx_path: Path | None = None) -> None:
        self.student = student  # the torch StudentPolicy the graph was exported from (config, reference)
        self.session = session
        self.name = name
        self.config = student.config
        self.nfe = student.nfe
        self.action_space = student.action_space
        self.metadata = metadata or {}
        self.onnx_path = onnx_path
        #: Rows never interact in the graph (no batch padding needed; kept for the benchmarks' switch).
        self.batch_invariant = False

    def noise_shape(self, batch: int) -> tuple[int, ...]:
        return self.student.noise_shape(batch)

    def act_normalised(self, state, noise: np.ndarray) -> np.ndarray:
        """Goal-frame actions / v_pref (B, 2) float32 in the action domain, for explicit noise."""
        robot, humans, mask = numpy_inputs(state)
        feeds = {"robot": robot, "humans": np.ascontiguousarray(humans, dtype=np.float32),
                 "mask": np.ascontiguousarray(mask, dtype=bool), "noise": np.ascontiguousarray(noise, np.float32)}
        return self.session.run(None, feeds)[0]

    def act(self, state, *, generator: Any = None, noise: Any = None) -> np.ndarray:
        from policies.action_space import to_velocity
        from policies.noise import draw_noise

        shape = self.noise_shape(state.batch_size)
        if noise is None:
            noise_np = draw_noise(shape, generator).numpy()
        else:
            noise_np = np.array(noise, dtype=np.float32)
            if noise_np.shape != shape:
                raise ValueError(f"noise must have shape {shape}, got {noise_np.shape}")
        return to_velocity(self.act_normalised(state, noise_np), state.v_pref, state.goal_heading, self.action_space)


def load_student_flow_onnx(*, checkpoint: str | os.PathLike | None = None, teacher: str | os.PathLike | None = None,
                           cache_dir: str | os.PathLike | None = None, intra_op_threads: int = 1,
                           inter_op_threads: int = 1, **unused: Any) -> OnnxStudentPolicy:
    """Registry factory: the shipped (or given) ``student_flow`` checkpoint, exported and run by ONNX Runtime."""
    if unused:
        raise TypeError(f"load_student_flow_onnx got unknown options {sorted(unused)}")
    from policies.students.policy import load_student

    student = load_student("student_flow", checkpoint=checkpoint if checkpoint is not None else
                           CHECKPOINTS / "student_flow", teacher=teacher)
    onnx_path = cached_export(student.model, student.metadata["weights_sha256"], cache_dir=cache_dir)
    session = make_session(onnx_path, intra_op_threads=intra_op_threads, inter_op_threads=inter_op_threads)
    return OnnxStudentPolicy(student, session, metadata=student.metadata, onnx_path=onnx_path)
