"""Output preflight: check that a file or folder can be written before any work starts.

Every command that writes something (``twin eval --out``, ``twin drive --video``, ``twin validate``)
calls these first, so a bad path is a one-line error before minutes of simulation rather than a
traceback after them. Nothing is created here except a probe file that is removed at once.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path cannot be written (one-line message naming the path and why)."""


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _probe_writable(folder: Path, what: Path) -> None:
    """Create and remove a file in `folder` (os.access says yes to root on read-only mounts)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".write_probe_", dir=folder)
    except OSError as err:
        raise OutputPathError(f"cannot write {what}: {folder} is not writable ({err.strerror})") from err
    os.close(fd)
    os.unlink(name)


def check_output_dir(path: str | os.PathLike) -> Path:
    """`path` as a Path if it is (or can be created as) a writable folder, else OutputPathError."""
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"output folder {p} exists and is not a folder")
    base = _nearest_existing(p.absolute())
    if not base.is_dir():
        raise OutputPathError(f"cannot create output folder {p}: {base} is a file, not a folder")
    _probe_writable(base, p)
    return p


def check_output_file(path: str | os.PathLike, *, suffixes: tuple[str, ...] = ()) -> Path:
    """`path` as a Path if a file can be written there (parent created later if missing), else OutputPathError."""
    p = Path(path).expanduser()
    if p.is_dir():
        raise OutputPathError(f"output file {p} is an existing folder")
    if suffixes and p.suffix.lower() not in suffixes:
        raise OutputPathError(f"output file {p} must end in {' or '.join(suffixes)}")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"output file {p} exists and is not writable")
    base = _nearest_existing(p.absolute().parent)
    if not base.is_dir():
        raise OutputPathError(f"cannot write {p}: {base} is a file, not a folder")
    _probe_writable(base, p)
    return p


def check_video_backend() -> str:
    """The MuJoCo offscreen GL backend if it renders here, else OutputPathError naming MUJOCO_GL=egl and osmesa.

    Renders one tiny frame of an empty model, which is what fails when no GL is available (MuJoCo
    reads MUJOCO_GL when it is first imported, so set it before starting Python).
    """
    import warnings

    backend = os.environ.get("MUJOCO_GL", "")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # GLFW warns about a missing DISPLAY before failing
            import mujoco

            model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
            with mujoco.Renderer(model, 8, 8) as renderer:
                renderer.update_scene(mujoco.MjData(model))
                renderer.render()
    except Exception as err:  # mujoco raises several types (FatalError, ImportError, OpenGL errors) per backend
        why = " ".join(str(err).split()) or type(err).__name__
        why = why if len(why) <= 100 else why[:97] + "..."
        raise OutputPathError(
            f"video needs an offscreen OpenGL backend and MUJOCO_GL={backend or '(unset)'} failed ({why}); "
            "set MUJOCO_GL=egl (GPU/EGL) or MUJOCO_GL=osmesa (software, apt install libosmesa6)"
        ) from err
    return backend or "default"
