"""Build every vargain FMU with pythonfmu (``vargain build``).

Each FMU gets a generated entry script that defines exactly one
:class:`pythonfmu.Fmi2Slave` subclass (the adapter classes of
:mod:`plant_fmu.slave`, :mod:`controller_fmu.slave` and
:mod:`reference_fmu.slave` do the mapping); the shared packages are
shipped as modules in the FMU's ``resources/`` folder, never copied into the
script.  ``resources/requirements.txt`` lists the third-party packages the FMU
imports (install them with ``pythonfmu deploy``), and
``resources/vargain_build.json`` records a hash of the sources so that the
orchestrator rebuilds stale FMUs automatically.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import orchestrator.fmu_build.native as native
from vargain import __version__
from vargain import native as runtime_native

#: (law, joint count) of every controller FMU.
CONTROLLER_FMUS = (
    ("sofpd", 2),
    ("pd", 2),
    ("sofpd", 3),
    ("pd", 3),
    ("pdv", 3),
    ("sinhv", 3),
    ("pid", 3),
    ("tanh", 3),
)


@dataclass(frozen=True)
class FmuSpec:
    """What one FMU is: its name, adapter class, class attributes and payload."""

    name: str
    base_module: str
    base_class: str
    attributes: dict[str, object]
    packages: tuple[str, ...]
    requirements: tuple[str, ...]
    description: str
    options: dict[str, bool] = field(default_factory=dict)

    @property
    def module_name(self) -> str:
        """Name of the generated entry script (unique per process)."""
        return f"vargain_fmu_{self.name}"


#: Laws whose torque always contains g(q), computed with pinocchio.  The classic
#: PD adds it only with ``gravity_compensation`` (default off for n = 2, on for
#: n = 3); SOF-PD never does.
_GRAVITY_LAWS = ("pdv", "sinhv", "pid", "tanh")

#: The optional-requirement line of a controller whose g(q) is off by default.
OPTIONAL_PIN = "# pin>=3.0  -- only with gravity_compensation = true"


def controller_requirements(law: str, n: int) -> tuple[str, ...]:
    """``requirements.txt`` lines of a controller FMU: what its default parameters import."""
    if law in _GRAVITY_LAWS or (law == "pd" and n == 3):
        return ("numpy>=1.26", "pin>=3.0")
    if law == "pd":
        return ("numpy>=1.26", OPTIONAL_PIN)
    return ("numpy>=1.26",)


def _controller(law: str, n: int) -> FmuSpec:
    name = f"{law}{n}"
    return FmuSpec(
        name=name,
        base_module="controller_fmu.slave",
        base_class="ControllerSlave",
        attributes={"law_name": law, "n_joints": n},
        packages=("vargain", "robot_models", "controller_fmu"),
        requirements=controller_requirements(law, n),
        description=f"{law} controller, {n} joints",
        options={"canHandleVariableCommunicationStepSize": False},
    )


def fmu_specs() -> list[FmuSpec]:
    """All FMUs of the project, in build order."""
    specs = [
        FmuSpec(
            name=f"plant_{robot}",
            base_module="plant_fmu.slave",
            base_class="PlantSlave",
            attributes={"robot": robot},
            packages=("vargain", "robot_models", "plant_fmu"),
            requirements=("numpy>=1.26", "pin>=3.0"),
            description=f"{robot} plant",
        )
        for robot in ("cicese2", "rotradi3")
    ]
    # n = 2 (cicese2): the SOF-PD paper's laws; n = 3 (rotradi3): every law.
    # PDv, SINHv, PID and Tanh have documented defaults only for rotradi3
    # (their gains are designed for its set-point and torque limits).
    for law, n in CONTROLLER_FMUS:
        specs.append(_controller(law, n))
    for kind, n in (("table3", 2), ("setpoint", 2), ("setpoint", 3), ("circle", 3)):
        specs.append(
            FmuSpec(
                name=f"reference_{kind}{n if kind == 'setpoint' else ''}",
                base_module="reference_fmu.slave",
                base_class="ReferenceSlave",
                attributes={"reference_kind": kind, "n_joints": n},
                packages=("vargain", "reference_fmu"),
                requirements=("numpy>=1.26",),
                description=f"{kind} reference, {n} joints",
            )
        )
    return specs


def spec_by_name(name: str) -> FmuSpec:
    """Look up an FMU spec; unknown names raise ``KeyError`` listing the known ones."""
    specs = {s.name: s for s in fmu_specs()}
    if name not in specs:
        raise KeyError(f"unknown FMU {name!r}; known FMUs: {', '.join(specs)}")
    return specs[name]


def _package_root(package: str) -> Path:
    module = __import__(package)
    return Path(module.__file__).resolve().parent


def _package_files(package: str) -> list[Path]:
    # Whole packages, never a subset: an FMU's resources/ folder is put first on
    # the host's sys.path, so a partial copy of a package would shadow the
    # host's own (a complete copy of the same build is harmless).  The host-only
    # ``orchestrator`` package is never shipped.
    # The compiled cores' sources and build declarations are shipped too (the
    # run-time loader finds a library by its source's digest, vargain.native).
    root = _package_root(package)
    files = []
    for path in sorted(root.rglob("*")):
        if not path.is_file() or "__pycache__" in path.parts:
            continue
        if path.suffix in _SHIPPED_SUFFIXES or _is_native_file(path):
            files.append(path)
    return files


_SHIPPED_SUFFIXES = (".py", ".urdf")


def _is_native_file(path: Path) -> bool:
    """A compiled core's source, header or build declaration (in a ``native/`` folder)."""
    return path.parent.name == "native" and (
        path.suffix in (*native.CORE_SUFFIXES, ".h", ".hpp")
        or path.name.endswith(runtime_native.DECLARATION_SUFFIX)
    )


def native_cores(
    spec: FmuSpec, compiled: dict[Path, Path | str] | None = None
) -> dict[str, Path | str]:
    """The compiled cores of the FMU's packages (compiled or taken from the cache).

    Parameters
    ----------
    spec : FmuSpec
    compiled : dict, optional
        A :func:`orchestrator.fmu_build.native.compile_tree` result covering these
        packages (``build_all`` compiles once for all FMUs); default: compile now.

    Returns
    -------
    dict
        Source path relative to ``resources/`` -> its library, or the reason it is
        unavailable here (the FMU then runs the Python path).
    """
    roots = [_package_root(package) for package in spec.packages]
    if compiled is None:
        compiled = native.compile_tree(roots)
    cores: dict[str, Path | str] = {}
    for root in roots:
        for source in native.core_sources(root):
            lib = compiled.get(source, "not compiled")
            cores[source.relative_to(root.parent).as_posix()] = lib
    return cores


def source_hash(spec: FmuSpec) -> str:
    """SHA-256 over the spec, every file the FMU ships and the native front library."""
    h = hashlib.sha256()
    h.update(native.SHIM_SOURCE.read_bytes())
    stock = native.stock_library()
    if stock.is_file():  # the pythonfmu binary the FMU ships
        h.update(stock.read_bytes())
    h.update(
        repr(
            (
                spec.name,
                spec.base_module,
                spec.base_class,
                sorted(spec.attributes.items()),
                spec.options,
                __version__,
            )
        ).encode()
    )
    for package in spec.packages:
        root = _package_root(package)
        for path in _package_files(package):
            h.update(str(path.relative_to(root.parent)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def model_identifier(spec: FmuSpec) -> str:
    """The FMU's model identifier: the name of its slave class (pythonfmu's rule)."""
    return "".join(part.capitalize() for part in spec.name.split("_")) + "Fmu"


def _entry_script(spec: FmuSpec) -> str:
    class_name = model_identifier(spec)
    attrs = "\n".join(f"    {k} = {v!r}" for k, v in spec.attributes.items())
    return (
        f'"""FMU entry script generated by `vargain build`: {spec.description}."""\n\n'
        f"from {spec.base_module} import {spec.base_class}\n\n\n"
        f"class {class_name}({spec.base_class}):\n"
        f'    """{spec.description} (vargain FMU {spec.name!r})."""\n\n'
        f"{attrs}\n"
    )


def build_fmu(
    spec: FmuSpec,
    out_dir: Path,
    *,
    shim: Path | None = None,
    cores: dict[Path, Path | str] | None = None,
) -> Path:
    """Build one FMU into ``out_dir`` and return its path.

    The FMU is built in a temporary folder, checked (:func:`fmu_problem`) and
    renamed into place, so a reader never sees a half-written file and two
    processes building the same FMU both end with a complete one.  With ``shim``
    (the compiled :mod:`orchestrator.fmu_build.native` front library) the Linux binary is the
    front library and the stock pythonfmu library sits beside it.  Each compiled core
    of the FMU's packages (:func:`native_cores`; ``cores`` is a
    :func:`~orchestrator.fmu_build.native.compile_tree` result to reuse) is put
    beside its source in ``resources/``; one that cannot be compiled here is left
    out with a warning (the FMU then runs its Python path).
    """
    from pythonfmu.builder import FmuBuilder

    out_dir.mkdir(parents=True, exist_ok=True)
    dest_file = out_dir / f"{spec.name}.fmu"
    with tempfile.TemporaryDirectory(prefix="vargain_build_") as tmp:
        tmpdir = Path(tmp)
        script = tmpdir / "script" / f"{spec.module_name}.py"
        script.parent.mkdir()
        script.write_text(_entry_script(spec))
        stage = tmpdir / "stage"
        project: list[Path] = []
        for package in spec.packages:
            root = _package_root(package)
            dest = stage / package
            for path in _package_files(package):
                target = dest / path.relative_to(root)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, target)
            project.append(dest)
        # compiled cores, each beside its source (where vargain.native looks first)
        shipped_cores = native_cores(spec, cores)
        shipped: dict[str, str | None] = {}
        digests: dict[str, str] = {}  # library (relative to resources/) -> its SHA-256
        for rel, lib in sorted(shipped_cores.items()):
            if isinstance(lib, Path):
                shipped_as = f"{Path(rel).parent.as_posix()}/{lib.name}"
                shutil.copy2(lib, stage / shipped_as)
                shipped[rel] = lib.name
                digests[shipped_as] = runtime_native.file_sha256(stage / shipped_as)
            else:
                shipped[rel] = None
                warnings.warn(
                    f"{spec.name}: shipping {rel} without its compiled library ({lib}); "
                    "the FMU runs the Python path (slower, same results)",
                    RuntimeWarning,
                    stacklevel=2,
                )
        extra = stage / "extra"
        extra.mkdir()
        (extra / "requirements.txt").write_text("\n".join(spec.requirements) + "\n")
        (extra / "vargain_build.json").write_text(
            json.dumps(
                {
                    "fmu": spec.name,
                    "vargain_version": __version__,
                    "source_hash": source_hash(spec),
                    "linux64_binary": "vargain-front" if shim is not None else "pythonfmu-stock",
                    "native_cores": shipped,
                    # vargain.native loads a shipped library only if its file has this digest
                    "native_sha256": digests,
                },
                indent=2,
            )
        )
        project += [extra / "requirements.txt", extra / "vargain_build.json"]
        options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
        options.update(spec.options)
        built = tmpdir / "out" / f"{spec.name}.fmu"
        built.parent.mkdir()
        try:
            FmuBuilder.build_FMU(script, dest=built, project_files=project, **options)
        finally:
            sys.modules.pop(spec.module_name, None)
            if str(script.parent) in sys.path:
                sys.path.remove(str(script.parent))
        if shim is not None:
            native.install_shim(built, shim, model_identifier(spec))
        problem = fmu_problem(built, spec)
        if problem:
            raise RuntimeError(f"building {spec.name} produced a broken FMU: {problem}")
        # A unique name beside the target (same file system, so the rename is
        # atomic), created with the umask's permissions like any other output.
        part = out_dir / f".{spec.name}.{os.getpid()}.{os.urandom(4).hex()}.fmu.part"
        try:
            with open(built, "rb") as src, open(part, "xb") as dst:
                shutil.copyfileobj(src, dst)
            os.replace(part, dest_file)
        except BaseException:
            part.unlink(missing_ok=True)
            raise
    return dest_file


def fmu_problem(path: Path, spec: FmuSpec) -> str | None:
    """Why ``path`` is not a complete, current build of ``spec`` (None if it is).

    Checks that the file is a readable zip whose members all pass their CRC, that
    it has its model description, its Linux binary (and the stock pythonfmu
    library beside a vargain front library) and its build record, and that the
    record's source hash is that of the current sources.
    """
    if not path.is_file():
        return "missing"
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            if bad is not None:
                return f"member {bad} is corrupt"
            names = set(zf.namelist())
            info = json.loads(zf.read("resources/vargain_build.json"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        return f"cannot be read ({type(exc).__name__}: {exc})"
    binary = f"binaries/{native.PLATFORM}/{model_identifier(spec)}.so"
    needed = ["modelDescription.xml", binary]
    if info.get("linux64_binary") == "vargain-front":
        needed.append(f"binaries/{native.PLATFORM}/{native.STOCK_LIBRARY}")
    libraries = []
    for rel, lib in (info.get("native_cores") or {}).items():
        if lib is not None:
            libraries.append(f"{Path(rel).parent.as_posix()}/{lib}")
    needed += [f"resources/{lib}" for lib in libraries]
    for name in needed:
        if name not in names:
            return f"lacks {name}"
    digests = info.get("native_sha256") or {}
    with zipfile.ZipFile(path) as zf:
        for lib in libraries:
            if hashlib.sha256(zf.read(f"resources/{lib}")).hexdigest() != digests.get(lib):
                return f"resources/{lib} does not match its recorded SHA-256"
    if info.get("source_hash") != source_hash(spec):
        return "built from other sources"
    return None


def fmu_is_current(path: Path, spec: FmuSpec) -> bool:
    """True if ``path`` is a complete FMU built from the current sources."""
    return fmu_problem(path, spec) is None


def front_library(tmpdir: Path) -> Path | None:
    """Compile the :mod:`orchestrator.fmu_build.native` front library into ``tmpdir`` (None if impossible).

    Where it cannot be compiled (no C compiler, not Linux) a warning says so and
    the FMUs carry pythonfmu's stock binary, whose teardown can abort the host
    process at exit (docs/fmus.md, "Native teardown").
    """
    try:
        return native.compile_teardown_shim(tmpdir / "vargain_front.so")
    except native.ShimUnavailableError as exc:
        warnings.warn(
            f"building the FMUs with pythonfmu's stock Linux binary: {exc}. Hosts of these "
            "FMUs may abort at exit with a heap corruption (see docs/fmus.md, 'Native "
            "teardown'); install a C compiler and rebuild with `vargain build` to avoid it.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None


def build_all(
    out_dir: Path,
    names: list[str] | None = None,
    *,
    force: bool = False,
    progress: bool = False,
) -> list[Path]:
    """Build the named FMUs (default: all) into ``out_dir``; skip current ones unless ``force``."""
    specs = fmu_specs() if not names else [spec_by_name(n) for n in names]
    # The compiled cores, once for all FMUs, into the cache where the source tree's
    # unit tests and plain-loop runs find them too (vargain.native.cache_dir).
    roots = sorted({_package_root(p) for s in specs for p in s.packages})
    if progress:  # say so before a long first compile (the plant core: ~2 min)
        cache = runtime_native.cache_dir()
        for root in roots:
            for source in native.core_sources(root):
                if not (cache / runtime_native.library_name(source)).is_file():
                    slow = " (C++ with pinocchio: about 2 minutes)" if source.suffix == ".cpp" else ""
                    print(
                        f"compiling core {source.name} into {cache}, once per source version{slow}",
                        file=sys.stderr,
                        flush=True,
                    )
    cores = native.compile_tree(roots, retry=force)
    if progress:
        for source, lib in cores.items():
            print(f"compiled core {source.name}: {lib}", file=sys.stderr, flush=True)
    todo = [s for s in specs if force or not fmu_is_current(out_dir / f"{s.name}.fmu", s)]
    if todo:
        with tempfile.TemporaryDirectory(prefix="vargain_native_") as tmp:
            shim = front_library(Path(tmp)) if sys.platform.startswith("linux") else None
            for spec in todo:
                if progress:
                    print(f"building {out_dir / (spec.name + '.fmu')}", file=sys.stderr, flush=True)
                build_fmu(spec, out_dir, shim=shim, cores=cores)
    return [out_dir / f"{s.name}.fmu" for s in specs]
