"""Build every vargain FMU for pythonfmu's runtime (``vargain build``).

An FMU's ``resources/`` holds

* ``vargain_fmu_<digest>/``: the project packages the FMU imports (whole packages)
  and pythonfmu's Python modules, *vendored*: under one top-level package named
  after the build's source hash, with every absolute import of one of them rewritten
  as a relative import (:func:`vendor_source`, which finds the import statements
  with :mod:`ast`);
* ``vargain_fmu_<name>_<digest>.py``: the entry script that pythonfmu's binary
  imports (named in ``slavemodule.txt``), i.e. the loader
  :mod:`orchestrator.fmu_build.fmu_loader` and one call that makes the FMU's class,
  one :class:`pythonfmu.Fmi2Slave` subclass of the shared adapter with the FMU's class
  attributes, from the vendored packages of the extraction being instantiated;
* ``requirements.txt`` (the third-party packages the FMU imports, for
  ``pythonfmu deploy``) and ``vargain_build.json`` (the build record: source hash,
  vendored package, Linux binary, compiled cores), by which stale FMUs are rebuilt.

No other name is importable from ``resources/``, so the FMU can shadow no package
of its host, and its code is its own whatever the host imported before
(docs/fmus.md, "Packaging").
"""

from __future__ import annotations

import ast
import gc
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import warnings
import zipfile
import zlib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree.ElementTree import tostring

import orchestrator.fmu_build.fmu_loader as fmu_loader
import orchestrator.fmu_build.native as native
from vargain import __version__
from vargain import native as runtime_native
from vargain.errors import ConfigurationError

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
    def label(self) -> str:
        """``vargain_fmu_<name>``: the ``__module__`` of the FMU's class (names it in messages)."""
        return f"vargain_fmu_{self.name}"


#: Packages an FMU can ship; an FMU vendors those it imports (``FmuSpec.packages``)
#: and pythonfmu, and an import of one it does not ship fails the build.
VENDORABLE = (
    "vargain",
    "robot_models",
    "plant_fmu",
    "controller_fmu",
    "reference_fmu",
    "pythonfmu",
)

#: Length of the source-hash prefix in the names of an FMU's vendored package and entry script.
DIGEST_CHARS = 16


def vendor_package(digest: str) -> str:
    """The top-level package of an FMU's vendored code (``vargain_fmu_<digest>``)."""
    return f"vargain_fmu_{digest[:DIGEST_CHARS]}"


def entry_module(spec: FmuSpec, digest: str) -> str:
    """The module name of an FMU's entry script (``vargain_fmu_<name>_<digest>``)."""
    return f"{spec.label}_{digest[:DIGEST_CHARS]}"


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
    # Whole packages (the unit of the import closure, docs/architecture.md); the
    # host-only ``orchestrator`` package is never shipped.  The compiled cores'
    # sources and build declarations are shipped too (the run-time loader finds a
    # library by its source's digest, vargain.native).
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


def _pythonfmu_files() -> list[Path]:
    """pythonfmu's Python modules (what its own builder ships in an FMU)."""
    import pythonfmu

    return sorted(Path(pythonfmu.__file__).resolve().parent.glob("*.py"))


def _line_starts(data: bytes) -> list[int]:
    starts = [0]
    for i, byte in enumerate(data):
        if byte == 0x0A:
            starts.append(i + 1)
    return starts


def vendor_source(text: str, module: str, shipped: Collection[str]) -> str:
    """``text`` of module ``module`` with its imports of vendored packages made relative.

    ``from controller_fmu.laws.base import X`` in ``controller_fmu/laws/pd.py``
    becomes ``from ...controller_fmu.laws.base import X``, ``import pythonfmu`` in a
    top-level module ``from .. import pythonfmu``, ``import vargain.native as n``
    ``from ..vargain import native as n``: the same names bound to the same modules,
    of the copy the import is part of.  The statements are found with :mod:`ast`
    (module level or not, ``TYPE_CHECKING`` blocks included), and only their module
    part is replaced, so every line keeps its number.

    Parameters
    ----------
    text : str
        The module's source.
    module : str
        Its dotted name (``controller_fmu.laws.pd``; a package's ``__init__`` is
        named after the package).
    shipped : collection of str
        The top-level packages vendored beside it.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        For an import of a package of :data:`VENDORABLE` that is not shipped, and for
        ``import a.b`` without ``as`` (it binds ``a``; write ``from a import b``).
    """
    data = text.encode()
    starts = _line_starts(data)
    is_package = module.split(".")[-1] == "__init__"
    parts = module.split(".")[:-1]
    dots = "." * (len(parts) + 1)
    if is_package:
        module = ".".join(parts)
    edits: list[tuple[int, int, bytes]] = []

    def offset(line: int, col: int) -> int:
        return starts[line - 1] + col

    def check(name: str, node: ast.stmt) -> bool:
        top = name.split(".")[0]
        if top not in VENDORABLE:
            return False
        if top not in shipped:
            raise ValueError(
                f"{module} line {node.lineno} imports {name}, which this FMU does not ship "
                f"(it ships {', '.join(sorted(shipped))})"
            )
        return True

    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if not check(node.module, node):
                continue
            start = offset(node.lineno, node.col_offset)
            found = re.match(rb"from\s+(" + re.escape(node.module.encode()) + rb")\b", data[start:])
            if found is None:
                raise ValueError(f"{module} line {node.lineno}: cannot locate {node.module}")
            edits.append((start + found.start(1), start + found.end(1), dots.encode() + found[1]))
        elif isinstance(node, ast.Import) and any(check(a.name, node) for a in node.names):
            pieces = []
            for alias in node.names:
                bound = f" as {alias.asname}" if alias.asname else ""
                head, _, tail = alias.name.rpartition(".")
                if alias.name.split(".")[0] not in VENDORABLE:
                    pieces.append(f"import {alias.name}{bound}")
                elif head and not alias.asname:
                    raise ValueError(
                        f"{module} line {node.lineno}: 'import {alias.name}' binds "
                        f"{alias.name.split('.')[0]!r}; write 'from {head} import {tail}'"
                    )
                else:
                    pieces.append(f"from {dots}{head} import {tail}{bound}")
            assert node.end_lineno is not None and node.end_col_offset is not None
            edits.append(
                (
                    offset(node.lineno, node.col_offset),
                    offset(node.end_lineno, node.end_col_offset),
                    "; ".join(pieces).encode(),
                )
            )
    for start, end, new in sorted(edits, reverse=True):
        data = data[:start] + new + data[end:]
    return data.decode()


def source_hash(spec: FmuSpec) -> str:
    """SHA-256 over the spec, every file the FMU ships and the native front library."""
    h = hashlib.sha256()
    h.update(native.SHIM_SOURCE.read_bytes())
    h.update(Path(fmu_loader.__file__).read_bytes())  # the entry script's loader
    h.update(Path(__file__).read_bytes())  # the layout and the import rewriting
    for path in _pythonfmu_files():
        h.update(path.name.encode())
        h.update(path.read_bytes())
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


def _fmu_call(spec: FmuSpec, package_dir: str) -> dict[str, object]:
    return {
        "package_dir": package_dir,
        "base_module": spec.base_module,
        "base_class": spec.base_class,
        "name": model_identifier(spec),
        "label": spec.label,
        "attributes": dict(spec.attributes),
    }


def _entry_script(spec: FmuSpec, package_dir: str) -> str:
    """The entry script: the loader's source and the call that makes the FMU's class."""
    call = _fmu_call(spec, package_dir)
    args = "".join(f"    {k}={v!r},\n" for k, v in call.items())
    return (
        Path(fmu_loader.__file__).read_text()
        + f"\n\n# ---- vargain build: {spec.description} (vargain FMU {spec.name!r})\n"
        + f"{call['name']} = fmu_class(\n    globals(),\n    locals(),\n{args})\n"
    )


def _stage_package(package: str, dest: Path, files: list[Path], root: Path, shipped) -> None:
    for path in files:
        rel = path.relative_to(root)
        target = dest / package / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".py":
            module = ".".join((package, *rel.with_suffix("").parts))
            target.write_text(vendor_source(path.read_text(), module, shipped))
        else:
            shutil.copy2(path, target)


def _model_description(spec: FmuSpec, resources: Path, package_dir: str) -> bytes:
    """modelDescription.xml from an instance of the staged FMU class (as pythonfmu's builder)."""
    fmu = fmu_loader.fmu_record(**_fmu_call(spec, package_dir), entry=None)  # type: ignore[arg-type]
    cls = fmu_loader.extraction_class(str(resources), fmu)
    instance = cls(instance_name="dummyInstance", resources=str(resources))
    options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True, **spec.options}
    xml = instance.to_xml()
    cosim = xml.find("CoSimulation")
    assert cosim is not None
    for option, value in options.items():
        cosim.set(option, str(value).lower())
    del instance, cls
    gc.collect()  # the instance's reference cycles: its extraction is unloaded now
    return parseString(tostring(xml, "UTF-8")).toprettyxml(encoding="UTF-8")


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
    beside its source in the vendored packages; one that cannot be compiled here is
    left out with a warning (the FMU then runs its Python path).
    """
    import pythonfmu

    out_dir.mkdir(parents=True, exist_ok=True)
    dest_file = out_dir / f"{spec.name}.fmu"
    digest = source_hash(spec)
    package_dir = vendor_package(digest)
    entry = entry_module(spec, digest)
    with tempfile.TemporaryDirectory(prefix="vargain_build_") as tmp:
        tmpdir = Path(tmp)
        resources = tmpdir / "resources"
        vendored = resources / package_dir
        vendored.mkdir(parents=True)
        shipped_packages = (*spec.packages, "pythonfmu")
        (vendored / "__init__.py").write_text(
            f'"""The packages of the vargain FMU {spec.name!r}, vendored by `vargain build`."""\n'
        )
        for package in spec.packages:
            root = _package_root(package)
            _stage_package(package, vendored, _package_files(package), root, shipped_packages)
        pythonfmu_root = Path(pythonfmu.__file__).resolve().parent
        _stage_package("pythonfmu", vendored, _pythonfmu_files(), pythonfmu_root, shipped_packages)
        (resources / f"{entry}.py").write_text(_entry_script(spec, package_dir))
        (resources / "slavemodule.txt").write_text(entry)
        # compiled cores, each beside its source (where vargain.native looks first)
        shipped_cores = native_cores(spec, cores)
        shipped: dict[str, str | None] = {}
        digests: dict[str, str] = {}  # library (relative to resources/) -> its SHA-256
        for rel, lib in sorted(shipped_cores.items()):
            if isinstance(lib, Path):
                shipped_as = f"{package_dir}/{Path(rel).parent.as_posix()}/{lib.name}"
                shutil.copy2(lib, resources / shipped_as)
                shipped[rel] = lib.name
                digests[shipped_as] = runtime_native.file_sha256(resources / shipped_as)
            else:
                shipped[rel] = None
                warnings.warn(
                    f"{spec.name}: shipping {rel} without its compiled library ({lib}); "
                    "the FMU runs the Python path (slower, same results)",
                    RuntimeWarning,
                    stacklevel=2,
                )
        (resources / "requirements.txt").write_text("\n".join(spec.requirements) + "\n")
        (resources / "vargain_build.json").write_text(
            json.dumps(
                {
                    "fmu": spec.name,
                    "vargain_version": __version__,
                    "source_hash": digest,
                    "package": package_dir,
                    "entry_module": entry,
                    "linux64_binary": "vargain-front" if shim is not None else "pythonfmu-stock",
                    "native_cores": shipped,
                    # vargain.native loads a shipped library only if its file has this digest
                    "native_sha256": digests,
                },
                indent=2,
            )
        )
        description = _model_description(spec, resources, package_dir)
        built = tmpdir / f"{spec.name}.fmu"
        identifier = model_identifier(spec)
        with zipfile.ZipFile(built, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", description)
            for path in sorted(resources.rglob("*")):
                if path.is_file() and "__pycache__" not in path.parts:
                    zf.write(path, f"resources/{path.relative_to(resources).as_posix()}")
            binaries = pythonfmu_root / "resources" / "binaries"
            for lib in sorted(binaries.rglob("*")):
                if lib.suffix in (".so", ".dll", ".dylib"):
                    folder = lib.parent.relative_to(binaries).as_posix()
                    zf.write(lib, f"binaries/{folder}/{identifier}{lib.suffix}")
        if shim is not None:
            native.install_shim(built, shim, identifier)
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
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError, zlib.error) as exc:
        return f"cannot be read ({type(exc).__name__}: {exc})"
    binary = f"binaries/{native.PLATFORM}/{model_identifier(spec)}.so"
    needed = ["modelDescription.xml", binary]
    if info.get("linux64_binary") == "vargain-front":
        needed.append(f"binaries/{native.PLATFORM}/{native.STOCK_LIBRARY}")
    package = info.get("package")
    if not isinstance(package, str) or f"resources/{package}/__init__.py" not in names:
        return "has no vendored package (an FMU of another vargain layout)"
    libraries = [
        f"{package}/{Path(rel).parent.as_posix()}/{lib}"
        for rel, lib in (info.get("native_cores") or {}).items()
        if lib is not None
    ]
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


def _refuse_standalone_target(path: Path) -> None:
    """Raise if ``path`` is a standalone FMU (a pythonfmu build would replace it)."""
    try:
        with zipfile.ZipFile(path) as zf:
            standalone = "resources/vargain_standalone.json" in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return
    if standalone:
        raise ConfigurationError(
            f"{path} is a standalone FMU; pythonfmu FMUs are built into the FMU folder and "
            f"the standalone ones into its standalone/ subfolder: pass that FMU folder "
            f"({path.parent.parent}) with fmu_kind='standalone' to use it"
        )


def build_all(
    out_dir: Path,
    names: list[str] | None = None,
    *,
    force: bool = False,
    progress: bool = False,
) -> list[Path]:
    """Build the named FMUs (default: all) into ``out_dir``; skip current ones unless ``force``.

    Raises
    ------
    ConfigurationError
        If a build would replace a standalone FMU (``out_dir`` is a standalone
        folder, :mod:`orchestrator.fmu_build.standalone`).
    """
    specs = fmu_specs() if not names else [spec_by_name(n) for n in names]
    # The compiled cores, once for all FMUs, into the cache where the source tree's
    # unit tests and plain-loop runs find them too (vargain.native.cache_dir).
    roots = sorted({_package_root(p) for s in specs for p in s.packages})
    if progress:  # say so before a long first compile (the plant core: about a minute of CPU)
        cache = runtime_native.cache_dir()
        for root in roots:
            for source in native.core_sources(root):
                if not (cache / runtime_native.library_name(source)).is_file():
                    slow = (
                        " (C++ with pinocchio: about a minute)" if source.suffix == ".cpp" else ""
                    )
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
    for spec in todo:
        _refuse_standalone_target(out_dir / f"{spec.name}.fmu")
    if todo:
        with tempfile.TemporaryDirectory(prefix="vargain_native_") as tmp:
            shim = front_library(Path(tmp)) if sys.platform.startswith("linux") else None
            for spec in todo:
                if progress:
                    print(f"building {out_dir / (spec.name + '.fmu')}", file=sys.stderr, flush=True)
                build_fmu(spec, out_dir, shim=shim, cores=cores)
    return [out_dir / f"{s.name}.fmu" for s in specs]
