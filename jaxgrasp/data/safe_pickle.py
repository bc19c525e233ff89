"""A restricted unpickler for TaskGrasp's metadata pickles (`class_list.pkl`, `misc.pkl`,
`graph_data.pkl`).

`pickle.load` runs whatever callable a file names (a `__reduce__` payload), so a data set could
execute code on the machine that loads it. These files only hold builtin containers, strings and
numbers, a networkx graph and possibly NumPy arrays; `load` admits exactly the globals those need
and refuses every other one before it is called.
"""

from __future__ import annotations

import importlib
import pickle

#: Globals other than networkx graph classes that the files' pickles may name.
_ALLOWED = {
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"),
    ("builtins", "bytearray"), ("builtins", "list"), ("builtins", "dict"), ("builtins", "tuple"),
    ("builtins", "str"), ("builtins", "int"), ("builtins", "float"), ("builtins", "bool"),
    ("builtins", "object"),
    # Protocol 0/1 pickles (Python 2 era) rebuild objects and bytes through these.
    ("copyreg", "_reconstructor"), ("_codecs", "encode"),
    ("collections", "OrderedDict"), ("collections", "defaultdict"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
}
#: networkx modules whose classes (graphs and the cached views a pickled graph carries) are
#: admitted.
_NETWORKX = ("networkx.classes.graph", "networkx.classes.digraph", "networkx.classes.multigraph",
             "networkx.classes.multidigraph", "networkx.classes.reportviews",
             "networkx.classes.coreviews")
_BUILTIN_ALIASES = {"__builtin__": "builtins", "copy_reg": "copyreg"}  # Python 2 module names


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        module = _BUILTIN_ALIASES.get(module, module)
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if module in _NETWORKX:
            obj = getattr(importlib.import_module(module), name, None)
            if isinstance(obj, type) and obj.__module__ == module:
                return obj
        raise pickle.UnpicklingError(
            f"refused global {module}.{name}: only builtin containers, strings, numbers, networkx "
            "graphs and NumPy arrays may appear in a TaskGrasp pickle")


def load(file) -> object:
    """Unpickles one object from the binary file object `file`, admitting only the safe globals.

    Raises:
      pickle.UnpicklingError: the file names any other global (nothing of it has run).
    """
    return _RestrictedUnpickler(file).load()
