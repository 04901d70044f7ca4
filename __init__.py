"""mrmap: distributed multi-robot 2D mapping over Eclipse Zenoh.

The folders beside this file are its subpackages: protocol <- mapping <- center, robot_agent
<- deploy (sim2d imports protocol only).
"""



def __getattr__(name: str):
    """`mrmap.__version__`, read from the installed metadata when first asked: importlib.metadata
    costs ~25 ms of every process's start (issue 19's warm start), and only --version needs it."""
    if name != "__version__":
        raise AttributeError(f"module 'mrmap' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mrmap")
    except PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"
