"""Build the bench's FMUs with pythonfmu, bundling the project packages they import.

``sbw-fusion build [--dest DIR]`` builds ``VehiclePlant.fmu``, ``SbwRackActuator.fmu``,
``Driver.fmu`` and ``SbwTorqueEstimator.fmu`` into ``build/fmus/`` (scripts that do not exist yet
are skipped with a message), then the native FMUs (``SbwTorqueEstimatorNative.fmu``, the
estimator in C, ...), each with its Python twin's interface (:mod:`fmu_src.builder.native_fmus`).

Inside an FMU, pythonfmu's wrapper puts ``resources/`` first on ``sys.path`` and imports the
module named in ``resources/slavemodule.txt``, so the project packages are laid out there as in
the repository: ``resources/fmu_src/`` (the modules of ``fmu_src/runtime/`` and
``fmu_src/models/`` the script and the base class import, with the ``__init__.py`` of each
package on their way) and ``resources/vehicle_models/`` (whole package with ``data/``), never
``__pycache__``. The script
itself is bundled as ``resources/<stem>_impl.py``; the module pythonfmu loads,
``resources/<stem>.py``, is a stub (pythonfmu 0.7.0's loader leaks what that module defines:
see ``fmu_src/runtime/pythonfmu_070.py``). Every built modelDescription is checked with
``fmpy.validation.validate_fmu``; its GUID is a hash of the bundled sources (see
``fmu_src.runtime.model_description.stable_guid``), so an unchanged model keeps its GUID. Set
``SOURCE_DATE_EPOCH`` to also pin ``generationDateAndTime``.

After pythonfmu, :func:`add_shim` compiles ``fmu_src/runtime/shim/fmi2_shim.c`` with ``gcc``,
with the FMU's model identifier and GUID compiled in, and makes it the FMU's Linux binary
``binaries/linux64/<modelIdentifier>.so``; pythonfmu's binary moves next to it as
``<modelIdentifier>_pythonfmu.so`` and every call is forwarded to it, with fmi2Fatal from a live
instance turned into fmi2Error, NULL log categories replaced, a foreign GUID refused at
fmi2Instantiate and a foreign or damaged state refused at fmi2DeSerializeFMUstate (see the
comment at the top of the C file). Without ``gcc`` the build fails. The Windows binary
(``binaries/win64``) is pythonfmu's own, unchanged: it still reports fmi2Fatal and checks
neither the GUID nor a state's header (the Python side still refuses a bad state, at
fmi2SetFMUstate). The same pass declares the model's ``max_step_size`` in the modelDescription
(:func:`declare_max_step`), so a host can refuse a longer step before it instantiates the FMU.
"""

from __future__ import annotations

import ast
import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path
from xml.etree import ElementTree

from fmu_src import current_name
from fmu_src.runtime import pythonfmu_070

REPO_ROOT = Path(__file__).resolve().parents[2]
FMU_SRC = REPO_ROOT / "fmu_src"
SHIM_SOURCE = FMU_SRC / "runtime" / "shim" / "fmi2_shim.c"
#: the base class every model script builds on (bundled with the modules it imports)
BASE_CLASS = FMU_SRC / "runtime" / "slave_base.py"

#: model identifier (the FMU's file name) -> script in fmu_src/
FMU_SCRIPTS = {
    "VehiclePlant": "models/vehicle_plant.py",
    "SbwRackActuator": "models/sbw_rack_actuator.py",
    "Driver": "models/driver.py",
    "SbwTorqueEstimator": "models/sbw_torque_estimator.py",
}

_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo")


class FmuBuildError(RuntimeError):
    """A build failed, or its modelDescription did not validate."""


def _imported_modules(path: Path) -> set[str]:
    """Dotted names of the modules a Python file imports (anywhere in it, absolute imports)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def _fmu_src_files(name: str) -> list[Path]:
    """The files of ``fmu_src`` that importing the dotted ``name`` (``fmu_src.<...>``) runs, as
    paths relative to ``fmu_src/``: the ``__init__.py`` of each subpackage on the way and the
    module itself (a name inside a module, ``fmu_src.runtime.values.ValueAccess``, is its module;
    a former name, ``fmu_src.slave_base``, the module now in its place; a name that is no file of
    ``fmu_src``, none)."""
    files: list[Path] = []
    folder = Path()
    for part in current_name(name).split(".")[1:]:
        if (FMU_SRC / folder / part / "__init__.py").is_file():
            folder = folder / part
            files.append(folder / "__init__.py")
        elif (FMU_SRC / folder / f"{part}.py").is_file():
            files.append(folder / f"{part}.py")
            break
        else:
            break
    return files


def _local_dependencies(script: Path) -> tuple[set[Path], set[str]]:
    """The ``fmu_src`` files and the other repository packages ``script`` needs, transitively.

    Returns
    -------
    fmu_src_files, packages
        Files inside ``fmu_src``, relative to it (e.g. ``{Path("runtime/__init__.py"),
        Path("runtime/slave_base.py")}``), and top-level repository package names (e.g.
        ``{"vehicle_models"}``).
    """
    fmu_src_files: set[Path] = set()
    packages: set[str] = set()
    todo = [script]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in _imported_modules(path):
            top = name.partition(".")[0]
            if top == "fmu_src":
                for file in _fmu_src_files(name):
                    fmu_src_files.add(file)
                    todo.append(FMU_SRC / file)
            elif (REPO_ROOT / top / "__init__.py").is_file():
                if top not in packages:
                    packages.add(top)
                    todo.extend((REPO_ROOT / top).rglob("*.py"))
    return fmu_src_files, packages


def _stage(script: Path, project_files: Sequence[Path], stage: Path) -> list[Path]:
    """Copy what the FMU needs under ``stage``; return the paths to hand to pythonfmu."""
    files, packages = _local_dependencies(script)
    files.update(_local_dependencies(BASE_CLASS)[0] | set(_fmu_src_files("fmu_src.runtime.slave_base")))
    fmu_src = stage / "fmu_src"
    fmu_src.mkdir(parents=True)
    shutil.copy2(FMU_SRC / "__init__.py", fmu_src / "__init__.py")
    for file in sorted(files):
        (fmu_src / file).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(FMU_SRC / file, fmu_src / file)
    staged = [fmu_src]
    names = {"fmu_src", script.name}
    for package in sorted(packages):
        shutil.copytree(REPO_ROOT / package, stage / package, ignore=_IGNORE)
        staged.append(stage / package)
        names.add(package)
    for extra in map(Path, project_files):
        if extra.name in names:
            continue  # already bundled (e.g. vehicle_models/ given explicitly)
        names.add(extra.name)
        if extra.is_dir():
            shutil.copytree(extra, stage / extra.name, ignore=_IGNORE)
        elif extra.is_file():
            shutil.copy2(extra, stage / extra.name)
        else:
            raise FmuBuildError(f"project file {extra} does not exist")
        staged.append(stage / extra.name)
    return staged


def build_fmu(script: Path, dest_dir: Path, project_files: Sequence[Path] = ()) -> Path:
    """Build one FMU from an :class:`~fmu_src.runtime.slave_base.SbwSlave` script.

    Parameters
    ----------
    script
        The model script; its module holds one SbwSlave subclass (named as the FMU).
    dest_dir
        Folder the FMU is written to (created if needed).
    project_files
        Extra files or folders to bundle at the top of ``resources/``.
        ``fmu_src/runtime/slave_base.py``, the ``fmu_src`` modules the script imports and the
        repository packages it imports (``vehicle_models/``) are bundled without being listed.

    Returns
    -------
    Path
        The built ``.fmu`` file.

    Raises
    ------
    FmuBuildError
        If pythonfmu fails or the modelDescription does not pass ``fmpy`` validation.
    """
    from pythonfmu import FmuBuilder

    script = Path(script).resolve()
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    added_root = str(REPO_ROOT) not in sys.path
    if added_root:
        sys.path.insert(0, str(REPO_ROOT))  # the script imports fmu_src and vehicle_models
    try:
        _import_from_repo(script)
        class_name, max_step = _model_class(script)
        with tempfile.TemporaryDirectory(prefix="sbw_fmu_stage_") as tmp:
            stage = Path(tmp)
            staged = _stage(script, project_files, stage / "resources")
            # The entry module pythonfmu loads is a stub; the model is <stem>_impl (see
            # fmu_src/runtime/pythonfmu_070.py: the loader leaks what the entry module defines).
            impl = f"{script.stem}_impl"
            shutil.copy2(script, stage / "resources" / f"{impl}.py")
            staged.append(stage / "resources" / f"{impl}.py")
            entry = stage / script.name
            resources = stage / "resources"
            bundled = tuple(sorted({Path(p.relative_to(resources).parts[0]).stem for p in staged}))
            entry.write_text(pythonfmu_070.entry_module_source(class_name, impl, class_name, bundled),
                             encoding="utf-8")
            sys.path.insert(0, str(stage / "resources"))
            _forget_modules(script.stem, impl)
            try:
                fmu = FmuBuilder.build_FMU(
                    entry,
                    dest=dest_dir,
                    project_files=staged,
                    canGetAndSetFMUstate=True,
                    canSerializeFMUstate=True,
                )
            except Exception as exc:
                raise FmuBuildError(f"building {script.name} failed: {exc}") from exc
            finally:
                _forget_modules(script.stem, impl)
                for folder in (str(stage), str(stage / "resources")):
                    while folder in sys.path:  # pythonfmu leaves the script's folder there
                        sys.path.remove(folder)
    finally:
        if added_root:
            sys.path.remove(str(REPO_ROOT))
    add_shim(Path(fmu), max_step)
    _validate(Path(fmu))
    return Path(fmu)


def _model_class(script: Path) -> tuple[str, float | None]:
    """The name of the Fmi2Slave subclass of ``script`` (the one pythonfmu would build) and its
    ``max_step_size`` (the longest step its fmi2DoStep accepts; None for a class without one)."""
    from pythonfmu.builder import get_model_class

    folder = str(script.parent)
    sys.path.insert(0, folder)
    try:
        cls = get_model_class(script)
        return cls.__name__, getattr(cls, "max_step_size", None)
    except Exception as exc:
        raise FmuBuildError(f"{script.name}: {exc}") from exc
    finally:
        sys.path.remove(folder)
        _forget_modules(script.stem)


def _forget_modules(*names: str) -> None:
    """Drop top-level modules of a build from ``sys.modules`` (the next build imports its own)."""
    for name in names:
        sys.modules.pop(name, None)


def _import_from_repo(script: Path) -> None:
    """Import the local packages from the repository before pythonfmu runs the script.

    pythonfmu executes the script from a temporary copy with that copy first on ``sys.path``;
    a package first imported then would point into a folder deleted after the build, and the
    next build would not find its submodules.
    """
    _, packages = _local_dependencies(script)
    for name in sorted(packages | {"fmu_src"}):
        for key in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
            file = getattr(sys.modules[key], "__file__", None)
            if file and not Path(file).resolve().is_relative_to(REPO_ROOT):
                del sys.modules[key]  # a stale copy from an earlier build
        importlib.import_module(name)


def compile_shim(out: Path, model: str = "", guid: str = "") -> Path:
    """Compile :data:`SHIM_SOURCE` into the shared library ``out`` with ``gcc``.

    ``model`` and ``guid``: the FMU's model identifier and GUID, compiled in: fmi2Instantiate
    refuses another GUID and fmi2DeSerializeFMUstate a state of another model or GUID (empty:
    neither is checked, for tests of the shim alone).

    Raises
    ------
    FmuBuildError
        If ``gcc`` is not on PATH or the compilation fails.
    """
    gcc = shutil.which("gcc")
    if gcc is None:
        raise FmuBuildError(
            f"gcc was not found on PATH: it is needed to compile the FMU shim "
            f"{SHIM_SOURCE.relative_to(REPO_ROOT)} (install gcc, e.g. apt-get install gcc)"
        )
    for what, value in (("model identifier", model), ("GUID", guid)):
        if not all(c.isalnum() or c in "-_{}" for c in value):
            raise FmuBuildError(f"the {what} {value!r} cannot be compiled into the shim")
    command = [gcc, "-O2", "-fPIC", "-shared", "-pthread", "-Wall", "-o", str(out),
               f'-DSBW_MODEL_IDENTIFIER="{model}"', f'-DSBW_GUID="{guid}"',
               str(SHIM_SOURCE), "-ldl"]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise FmuBuildError(f"compiling the FMU shim failed:\n{' '.join(command)}\n{done.stderr}")
    return out


#: The vendor annotation that declares the longest communication step an FMU accepts (FMI 2.0 has
#: no attribute for it); sim_harness.cosim.fmus reads the same names (the engine imports nothing
#: of the project) and refuses a longer step before it instantiates the FMU.
MAX_STEP_TOOL, MAX_STEP_ELEMENT = "sbw-fusion", "MaxCommunicationStepSize"


def declare_max_step(model_description: bytes, max_step_size: float) -> bytes:
    """``model_description`` with the vendor annotation that declares the longest communication
    step (s) fmi2DoStep accepts (:data:`MAX_STEP_ELEMENT`: a host checks a run's step against it
    before instantiating), inserted as text before ``<ModelVariables>`` (where the FMI 2.0 schema
    puts VendorAnnotations), the rest of the text unchanged. The GUID does not depend on it (it
    hashes the sources)."""
    if b"<VendorAnnotations" in model_description:
        raise FmuBuildError("the modelDescription already has VendorAnnotations (declare_max_step applied twice?)")
    at = model_description.find(b"<ModelVariables")
    if at < 0:
        raise FmuBuildError("the modelDescription has no ModelVariables")
    line = model_description.rfind(b"\n", 0, at) + 1
    indent = model_description[line:at]
    block = (f'<VendorAnnotations>\n{indent.decode()}\t<Tool name="{MAX_STEP_TOOL}">\n'
             f'{indent.decode()}\t\t<{MAX_STEP_ELEMENT} value="{max_step_size!r}" unit="s"/>\n'
             f'{indent.decode()}\t</Tool>\n{indent.decode()}</VendorAnnotations>\n{indent.decode()}').encode()
    return model_description[:at] + block + model_description[at:]


def add_shim(fmu: Path, max_step_size: float | None = None) -> None:
    """Make the C shim the FMU's Linux binary, pythonfmu's binary the one it forwards to.

    ``binaries/linux64/<id>.so`` becomes ``binaries/linux64/<id>_pythonfmu.so`` and the shim is
    added as ``binaries/linux64/<id>.so`` (same timestamp, mode 755). The zip is rewritten to a
    temporary file next to it, then renamed over it. Linux binaries only: ``binaries/win64`` is
    left as pythonfmu built it. ``max_step_size``: declared in the modelDescription
    (:func:`declare_max_step`) in the same pass.
    """
    identifier = fmu.stem  # pythonfmu names the FMU after its modelIdentifier
    binary = f"binaries/linux64/{identifier}.so"
    moved = f"binaries/linux64/{identifier}_pythonfmu.so"
    with tempfile.TemporaryDirectory(prefix="sbw_fmu_shim_") as tmp:
        with zipfile.ZipFile(fmu) as zin:
            guid = ElementTree.fromstring(zin.read("modelDescription.xml")).get("guid", "")
        shim = compile_shim(Path(tmp) / f"{identifier}.so", identifier, guid).read_bytes()
        handle, tmp_name = tempfile.mkstemp(prefix=f".{fmu.name}.", suffix=".tmp", dir=fmu.parent)
        os.close(handle)
        try:
            with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(tmp_name, "w") as zout:
                names = zin.namelist()
                if binary not in names or moved in names:
                    raise FmuBuildError(f"{fmu.name}: expected {binary} from pythonfmu and no "
                                        f"{moved} (shim added twice?)")
                for info in zin.infolist():
                    data = zin.read(info)
                    if info.filename == "modelDescription.xml" and max_step_size is not None:
                        data = declare_max_step(data, max_step_size)
                    if info.filename != binary:
                        zout.writestr(info, data)
                        continue
                    for name, content in ((moved, data), (binary, shim)):
                        entry = zipfile.ZipInfo(name, date_time=info.date_time)
                        entry.compress_type = info.compress_type
                        entry.external_attr = 0o100755 << 16
                        zout.writestr(entry, content)
            os.chmod(tmp_name, fmu.stat().st_mode & 0o777)  # mkstemp made it 0600
            os.replace(tmp_name, fmu)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise


def _validate(fmu: Path) -> None:
    try:
        from fmpy.validation import validate_fmu
    except ImportError:
        print(f"fmpy is not installed: {fmu.name} was not validated", file=sys.stderr)
        return
    problems = validate_fmu(str(fmu))
    if problems:
        raise FmuBuildError(f"{fmu.name} does not validate:\n- " + "\n- ".join(problems))


def build_all(dest_dir: Path = Path("build/fmus")) -> list[Path]:
    """Build every FMU of :data:`FMU_SCRIPTS` whose script exists, then the native FMUs whose
    twins were built (:func:`fmu_src.builder.native_fmus.build_native_fmus`); return the FMU
    paths."""
    built = []
    for identifier, script_name in FMU_SCRIPTS.items():
        script = FMU_SRC / script_name
        if not script.is_file():
            print(f"skipping {identifier}.fmu: {script.relative_to(REPO_ROOT)} does not exist yet")
            continue
        fmu = build_fmu(script, dest_dir)  # the packages it imports are found and bundled
        if fmu.name != f"{identifier}.fmu":
            raise FmuBuildError(
                f"{script.name} built {fmu.name}; its SbwSlave subclass must be named {identifier}"
            )
        print(f"built {fmu}")
        built.append(fmu)
    from fmu_src.builder.native_fmus import build_native_fmus
    from fmu_src.native.specs import NativeBuildError

    try:  # each takes its interface from its twin, built above
        native = build_native_fmus(dest_dir)
    except NativeBuildError as exc:
        raise FmuBuildError(str(exc)) from None
    for fmu in native:
        print(f"built {fmu}")
    built.extend(native)
    return built
