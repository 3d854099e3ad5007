import pytest


@pytest.fixture(scope="session")
def gl_backend():
    """The offscreen GL backend, or skip where this machine has none (the CLI tests its error separately)."""
    from twin.viz.video import GLBackendError, select_backend

    try:
        return select_backend()
    except GLBackendError as exc:
        pytest.skip(str(exc))
