"""TaskGrasp data: the reader (`load_taskgrasp`) and the synthetic-world writer (`make_dataset`).

Names resolve lazily so that `jaxgrasp.data.commands` (imported by `jaxgrasp --help`) stays light.
"""

import importlib

#: `make_dataset`'s default size: 13 classes x 10 instances = 130 objects, about 3-7 minutes on 2
#: cores. Here so that `jaxgrasp --help` does not import the world.
DEFAULT_INSTANCES_PER_CLASS = 10

_EXPORTS = {
    "GraspLine": "taskgrasp", "TaskGraspData": "taskgrasp", "load_taskgrasp": "taskgrasp",
    "make_dataset": "writer", "object_mesh": "writer", "subsample_and_pad": "clouds",
}
__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"jaxgrasp.data.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'jaxgrasp.data' has no attribute {name!r}")
