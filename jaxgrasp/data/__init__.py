"""TaskGrasp data: the reader (`load_taskgrasp`) and the synthetic-world writer (`make_dataset`).

Names resolve lazily so that `jaxgrasp.data.commands` (imported by `jaxgrasp --help`) stays light.
"""

import importlib

#: `make_dataset`'s default size: 13 classes x 15 instances = 195 objects (TaskGrasp has 191),
#: 64 labelled grasps each. Here so that `jaxgrasp --help` does not import the world.
DEFAULT_INSTANCES_PER_CLASS = 15
#: Antipodal grasps labelled per object. TaskGrasp has about 25; 64 gives a small task part (a
#: mug's handle, ~11 % of the grasps) a few positives per object instead of two or three.
DEFAULT_GRASPS_PER_OBJECT = 64

_EXPORTS = {
    "GraspLine": "taskgrasp", "TaskGraspData": "taskgrasp", "load_taskgrasp": "taskgrasp",
    "make_dataset": "writer", "object_mesh": "writer", "subsample_and_pad": "clouds",
}
__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"jaxgrasp.data.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'jaxgrasp.data' has no attribute {name!r}")
