"""The loader at the head of every vargain FMU's entry script (standard library only).

``vargain build`` copies this module's source text into each FMU's entry script
``resources/vargain_fmu_<name>_<digest>.py`` and appends one call of
:func:`fmu_class`; the build also calls :func:`extraction_class` itself to write the
model description.  Nothing here imports a vargain package.

How pythonfmu 0.7.0 loads a Python FMU (``PySlaveInstance.cpp``), at every
``fmi2Instantiate``: it inserts the extraction's ``resources/`` folder at
``sys.path[0]``, imports the module named in ``resources/slavemodule.txt`` (this
script; a module already in ``sys.modules`` is reused), executes the script's text
once more with that module's dictionary as globals and a fresh dictionary as locals,
and takes the ``Fmi2Slave`` subclass named there *from the module*.  It never removes
the ``sys.path`` entry, and it calls ``Py_DECREF`` on the module's borrowed dictionary.

What this loader does with that:

* **one copy of the code per extraction.**  The FMU's packages sit in
  ``resources/vargain_fmu_<digest>/`` with every import between them written as a
  relative import (the build rewrites them), so the folder can be imported under any
  name.  Each extraction folder is imported under its own name,
  ``vargain_fmu_<digest>_<hash of the folder's path>``: two FMUs of different builds,
  two extractions of the same build and the host's own ``vargain`` never share a
  module, and every ``__file__`` (URDF files, compiled cores) is that of the
  extraction the instance was created from;
* **nothing on ``sys.path``.**  The ``resources/`` entry pythonfmu inserted is removed
  again as soon as the script has run (the vendored packages are found through their
  own ``__path__``); ``resources/`` holds no importable name but this script's and
  the vendored package's, so not even while it is on ``sys.path`` can it shadow a
  host package;
* **nothing left of a freed FMU.**  Instances are counted per extraction; when the
  last one is deallocated (at ``fmi2FreeInstance``, or at the next garbage collection
  when it is part of a reference cycle) the extraction's modules leave
  ``sys.modules``, its folders leave ``sys.path_importer_cache`` and ``linecache``,
  and once no extraction of the build is left, the entry script's module leaves
  ``sys.modules`` too.  An instance that pythonfmu's error handling leaks (see
  ``VargainSlave._fail``) is never deallocated, so its extraction stays loaded;
* **the borrowed dictionary.**  The second execution of the script adds the one
  reference pythonfmu's ``findClass`` takes away from the module's dictionary
  (:func:`_balance_find_class`), so the dictionary is freed exactly when the module
  and its functions are;
* **which extraction.**  pythonfmu does not tell the script which ``resources/`` it
  loads from; the script takes the entry it just inserted at ``sys.path[0]`` (the
  first ``sys.path`` entry that holds the script).  The
  instance itself is told (its ``resources`` argument): if a concurrent instantiation
  in another thread made the script choose another extraction of the same build,
  the instance is created from its own extraction instead (:func:`_subclass`);
* **no class at the top level.**  findClass leaks a list of the ``__mro__`` of every
  class it finds among the script's names, so it is shown a stub (:func:`_stub`).
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib
import importlib.util
import linecache
import os
import sys
import threading
import types
import weakref
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing import Any

# No class is defined at the top level of this script: pythonfmu's findClass leaks
# a list of the ``__mro__`` of every class it finds in the script's namespace, at
# every fmi2Instantiate, so such a class (and all it references) would never be
# freed.  Records are SimpleNamespaces; the FMU class pythonfmu inspects is a
# two-class stub per class name (:func:`_stub`).

_lock = threading.RLock()
#: Loaded extractions of this build: real path of ``resources/`` -> :func:`_extraction`.
_extractions: dict[str, types.SimpleNamespace] = {}
#: The stub class of each FMU class name (:func:`_stub`), shared by every import of
#: every entry script in the process: the MRO lists pythonfmu leaks keep each stub it
#: has seen for the life of the process anyway, so a stub made per import (the entry
#: script is imported again after its last extraction was unloaded) would be one
#: more pair of classes kept at every such ``fmi2Instantiate``.
_stubs: dict[str, type] = sys.__dict__.setdefault("_vargain_fmu_stubs", {})


def _extraction(resources: str, package: str, fmu: types.SimpleNamespace) -> types.SimpleNamespace:
    """One extraction folder of this build, imported under its own package name."""
    # ``spelled``: the resource paths instances were created with that name this folder
    # (an fmi2Reset creates the next instance with the same string: no realpath again)
    return types.SimpleNamespace(
        resources=resources, package=package, fmu=fmu, live=0, cls=None, modules={}, spelled=set()
    )


def fmu_record(
    package_dir: str,
    base_module: str,
    base_class: str,
    name: str,
    label: str,
    attributes: dict[str, Any],
    entry: str | None,
) -> types.SimpleNamespace:
    """What the entry script says about its FMU (the arguments of :func:`fmu_class`)."""
    return types.SimpleNamespace(
        package_dir=package_dir,
        base_module=base_module,
        base_class=base_class,
        name=name,
        label=label,
        attributes=dict(attributes),
        entry=entry,
    )


def _stub(name: str) -> type:
    """``name(Fmi2Slave)``: what pythonfmu's findClass looks for in the script's locals.

    findClass takes the *name* of the class whose ``__mro__`` holds a class named
    ``Fmi2Slave`` deepest, then reads that name from the module, where
    :func:`fmu_class` has put the extraction's real class.  The stub is made once
    per class name and process, so the MRO lists pythonfmu leaks reference nothing
    else.
    """
    if name not in _stubs:
        base = type("Fmi2Slave", (), {"__doc__": "pythonfmu's findClass looks for this name"})
        _stubs[name] = type(name, (base,), {"__doc__": "read by name: see fmu_class"})
    return _stubs[name]


def fmu_class(
    module_globals: dict[str, Any],
    module_locals: dict[str, Any],
    *,
    package_dir: str,
    base_module: str,
    base_class: str,
    name: str,
    label: str,
    attributes: dict[str, Any],
) -> type:
    """The FMU's slave class for the extraction pythonfmu is instantiating (entry script).

    Parameters
    ----------
    module_globals, module_locals : dict
        ``globals()`` and ``locals()`` of the entry script's top level: the same
        dictionary when Python imports the script, two when pythonfmu re-executes it.
    package_dir : str
        Folder of the vendored packages in ``resources/`` (``vargain_fmu_<digest>``).
    base_module, base_class : str
        The adapter class, relative to the vendored packages (``controller_fmu.slave``,
        ``ControllerSlave``).
    name : str
        The class name, which is the FMU's model identifier (``Pd2Fmu``).
    label : str
        The class's ``__module__``, ``vargain_fmu_<fmu name>``: the adapter names the
        FMU in its messages after it.
    attributes : dict
        Class attributes of the FMU (law and joint count, robot, reference kind).

    Returns
    -------
    type
        The class, which is also bound in ``module_globals`` (where pythonfmu reads
        it); when pythonfmu re-executes the script, the stub it inspects instead
        (:func:`_stub`), and what it reads is a subclass of its own for the
        instance it is creating (``next_instance_class``: the adapter's state
        calls run on the instance's class, see ``VargainSlave._own_class``).
    """
    rerun = module_locals is not module_globals
    if rerun:
        _balance_find_class(module_globals)
    entry = module_globals["__name__"]
    fmu = fmu_record(package_dir, base_module, base_class, name, label, attributes, entry)
    with _lock:
        resources = _current_resources(entry, module_globals.get("__file__"))
        cls = _class_of(resources, fmu)
        _forget_search_path(resources)
        module_globals[name] = cls.next_instance_class() if rerun else cls
        return _stub(name) if rerun else cls


def extraction_class(resources: str, fmu: types.SimpleNamespace) -> type:
    """The slave class of the extraction at ``resources`` (loaded if needed)."""
    with _lock:
        return _class_of(os.path.realpath(resources), fmu)


def loaded() -> dict[str, str]:
    """Loaded extractions: real path of ``resources/`` -> package name (for tests)."""
    with _lock:
        return {key: ext.package for key, ext in _extractions.items()}


def _balance_find_class(module_globals: dict[str, Any]) -> None:
    # pythonfmu's findClass ends with Py_DECREF(PyModule_GetDict(module)), a reference
    # it never owned, after every execution of this script in that dictionary; one
    # reference more per execution keeps the count exact (docs/fmus.md, work-around 1).
    _add_reference(module_globals)


def _add_reference(obj: object) -> None:
    """``Py_IncRef(obj)``: a reference that no Python object holds (and none releases)."""
    incref = ctypes.PYFUNCTYPE(None, ctypes.py_object)(("Py_IncRef", ctypes.pythonapi))
    incref(obj)


def _current_resources(entry: str, script: str | None) -> str:
    """The ``resources/`` folder pythonfmu is instantiating from (see the module docstring)."""
    filename = entry + ".py"
    for path in [p for p in sys.path if isinstance(p, str) and p]:
        if os.path.isfile(os.path.join(path, filename)):
            return os.path.realpath(path)
    if script:  # the import itself, with its own folder
        return os.path.realpath(os.path.dirname(script))
    raise ImportError(f"{entry}: no resources folder with {filename} on sys.path")


def _forget_search_path(resources: str) -> None:
    sys.path[:] = [
        p for p in sys.path if not (isinstance(p, str) and p and os.path.realpath(p) == resources)
    ]


def _class_of(resources: str, fmu: types.SimpleNamespace) -> type:
    ext = _extractions.get(resources)
    if ext is None:
        ext = _load(resources, fmu)
        _extractions[resources] = ext
    assert ext.cls is not None
    return ext.cls


def _package_name(resources: str, fmu: types.SimpleNamespace) -> str:
    base = f"{fmu.package_dir}_{hashlib.sha256(resources.encode()).hexdigest()[:12]}"
    name, n = base, 1
    while name in sys.modules:  # left by another copy of this script
        name, n = f"{base}_{n}", n + 1
    return name


def _load(resources: str, fmu: types.SimpleNamespace) -> types.SimpleNamespace:
    root = os.path.join(resources, fmu.package_dir)
    package = _package_name(resources, fmu)
    spec = importlib.util.spec_from_file_location(
        package, os.path.join(root, "__init__.py"), submodule_search_locations=[root]
    )
    if spec is None or spec.loader is None:
        raise ImportError(f"{fmu.label}: cannot import {root}")
    module = importlib.util.module_from_spec(spec)
    ext = _extraction(resources, package, fmu)
    sys.modules[package] = module
    try:
        spec.loader.exec_module(module)
        base = getattr(importlib.import_module(f"{package}.{fmu.base_module}"), fmu.base_class)
        ext.cls = _subclass(base, ext)
    except BaseException:
        _unload(ext)
        raise
    return ext


def _subclass(base: type, ext: types.SimpleNamespace) -> type:
    fmu = ext.fmu

    def __new__(cls: type, **kwargs: Any) -> Any:  # noqa: N807 - the class's constructor
        resources = kwargs.get("resources")
        if not isinstance(resources, str) or resources in ext.spelled:
            own = ext.resources
        else:
            own = os.path.realpath(resources)
            if own == ext.resources:
                ext.spelled.add(resources)
        if own != ext.resources:
            # A concurrent instantiation made the script pick this extraction; the
            # instance is created from its own.  pythonfmu releases the class it
            # holds (this one) as if it were the instance's (twice after an error, see
            # VargainSlave._fail): it is kept for the life of the process.
            _add_reference(cls)
            with _lock:
                other = _class_of(own, fmu)
            return other(**kwargs)
        with _lock:
            if ext.resources not in _extractions:  # fmi2Reset freed the last instance
                _revive(ext)
            ext.live += 1
        self = super(created, cls).__new__(cls)
        finalizer = weakref.finalize(self, _release, ext)
        finalizer.atexit = False
        return self

    namespace = {
        **fmu.attributes,
        "__module__": fmu.label,
        "__qualname__": fmu.name,
        "__new__": __new__,
    }
    created = types.new_class(fmu.name, (base,), {}, lambda ns: ns.update(namespace))
    return created


def _release(ext: types.SimpleNamespace) -> None:
    """One instance of ``ext`` was deallocated; unload ``ext`` after its last one."""
    with _lock:
        ext.live -= 1
        if ext.live > 0 or _extractions.get(ext.resources) is not ext:
            return
        del _extractions[ext.resources]
        _unload(ext)
        if not _extractions and ext.fmu.entry is not None:
            module = sys.modules.get(ext.fmu.entry)
            if module is not None and module.__dict__ is globals():
                del sys.modules[ext.fmu.entry]


def _revive(ext: types.SimpleNamespace) -> None:
    for name, module in ext.modules.items():
        sys.modules.setdefault(name, module)
    ext.modules = {}
    _extractions[ext.resources] = ext


def _unload(ext: types.SimpleNamespace) -> None:
    """Remove every trace of ``ext`` from the interpreter's import state."""
    names = [n for n in sys.modules if n == ext.package or n.startswith(ext.package + ".")]
    ext.modules = {n: sys.modules.pop(n) for n in names}
    _forget_search_path(ext.resources)
    prefix = ext.resources + os.sep
    for key in list(sys.path_importer_cache):
        if isinstance(key, str) and key:
            real = os.path.realpath(key)
            if real == ext.resources or real.startswith(prefix):
                sys.path_importer_cache.pop(key, None)
    for key in [k for k in linecache.cache if k.startswith(prefix)]:
        linecache.cache.pop(key, None)
