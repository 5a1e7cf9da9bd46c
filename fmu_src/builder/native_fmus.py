"""Build the bench's native FMUs: C99 models on one FMI 2.0 layer, no Python at run time.

``sbw-fusion build --native [ID ...] [--dest DIR]`` (``make fmus`` builds them after the pythonfmu FMUs)
builds every FMU of :data:`~fmu_src.native.specs.NATIVE_FMUS` whose Python twin is in ``DIR``.
Each is described by a :class:`~fmu_src.native.specs.NativeFmu` spec: the model's C sources (its
equations and its adapter to the layer, see ``fmu_src/native/fmi/sbw_fmu.h``), the C data struct
its variables live in, its Python twin and the parameter dataclasses. From them the builder
makes an FMI 2.0 co-simulation FMU:

- **its interface is the twin's**: the modelDescription is that of the Python FMU (same
  variables, value references, units, causalities, starts and descriptions) with its own model
  identifier, GUID and capability flags (``needsExecutionTool="false"``,
  ``canBeInstantiatedOnlyOncePerProcess="false"``, FMU states and their serialization) and
  ``<SourceFiles>``;
- **the table of variables** (``sbw_variables.c``/``.h``) is generated from that
  modelDescription, from the twin's starting values of its outputs and from the parameter
  dataclasses (:mod:`fmu_src.native.variable_table`);
- **binaries**: ``linux64`` with gcc and ``win64`` with Debian's MinGW-w64 gcc
  (``x86_64-w64-mingw32-gcc``; without it the FMU has no win64 binary and the build says so),
  both with :data:`CFLAGS` (C99, no fused multiply-add, no fast math, ``pow`` kept a call: the
  C must give the Python's doubles), linked against libc and libm only (``-static-libgcc`` on
  Windows); a warning fails the build;
- ``sources/`` holds every C file and header (the layer, the model, the files of
  ``vehicle_models/csrc`` it uses, the generated table), so an importer can compile the FMU;
- a spec may add files next to the FMU: the estimator's FMI cross-check files go in
  ``cross-check/SbwTorqueEstimatorNative/`` (:mod:`fmu_src.native.cross_check`).

The GUID is a hash of the interface and the sources, so an unchanged FMU keeps it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from collections.abc import Sequence
from pathlib import Path
from xml.etree import ElementTree

from fmu_src.native.specs import ESTIMATOR, NATIVE_FMUS, REPO_ROOT, NativeBuildError, NativeFmu
from fmu_src.native.variable_table import variable_table

CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fno-builtin-pow", "-Wall", "-Wextra",
          "-pedantic", "-shared")
MINGW_GCC = "x86_64-w64-mingw32-gcc"


# --- the modelDescription --------------------------------------------------------------------


def _interface(model_description: bytes) -> bytes:
    """The Python FMU's modelDescription without what differs between builds (GUID, date) and
    without its VendorAnnotations (added after the GUID was made, see fmu_src.builder.python_fmus.declare_max_step)."""
    root = ElementTree.fromstring(model_description)
    for key in ("guid", "generationDateAndTime"):
        root.attrib.pop(key, None)
    for vendor in root.findall("VendorAnnotations"):  # the declared step: spec.max_step_size is hashed
        root.remove(vendor)
    return ElementTree.tostring(root)


def native_guid(spec: NativeFmu, model_description: bytes) -> str:
    """A hash of the interface, the hand-written C sources and headers, and the flags."""
    digest = hashlib.sha256(spec.identifier.encode())
    digest.update(_interface(model_description))
    for path in spec.files():
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    digest.update(" ".join(CFLAGS).encode())
    digest.update(f"{spec.data_type} {sorted(spec.places.items())} {spec.parameter_sets} "
                  f"{spec.max_step_size!r} {spec.layer_checks} {spec.arrays}".encode())
    return str(uuid.UUID(bytes=digest.digest()[:16], version=4))


def native_model_description(spec: NativeFmu, model_description: bytes, guid: str) -> bytes:
    """The Python FMU's modelDescription made the native FMU's."""
    root = ElementTree.fromstring(model_description)
    root.set("modelName", spec.identifier)
    root.set("guid", guid)
    root.set("generationTool", "SBW test bench, fmu_src/builder/native_fmus.py (C99)")
    root.set("description", root.get("description", "") + " (native C build: no Python at run time)")
    cs = root.find("CoSimulation")
    if cs is None:
        raise NativeBuildError(f"{spec.twin}'s modelDescription has no CoSimulation element")
    for key, value in (("modelIdentifier", spec.identifier), ("needsExecutionTool", "false"),
                       ("canHandleVariableCommunicationStepSize", "true"), ("canInterpolateInputs", "false"),
                       ("canBeInstantiatedOnlyOncePerProcess", "false"), ("canNotUseMemoryManagementFunctions", "true"),
                       ("canGetAndSetFMUstate", "true"), ("canSerializeFMUstate", "true"),
                       ("providesDirectionalDerivative", "false")):
        cs.set(key, value)
    from fmu_src.builder.python_fmus import MAX_STEP_ELEMENT, MAX_STEP_TOOL

    for declared in root.iterfind(f"VendorAnnotations/Tool[@name='{MAX_STEP_TOOL}']/{MAX_STEP_ELEMENT}"):
        declared.set("value", repr(spec.max_step_size))  # the twin's, compiled in as SBW_MAX_STEP_SIZE
    for old in cs.findall("SourceFiles"):
        cs.remove(old)
    files = ElementTree.SubElement(cs, "SourceFiles")
    for path in spec.files():
        if path.suffix == ".c":
            ElementTree.SubElement(files, "File", name=path.name)
    ElementTree.SubElement(files, "File", name="sbw_variables.c")
    ElementTree.indent(root, space="\t")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ElementTree.tostring(root, encoding="utf-8") + b"\n"


# --- compiling -------------------------------------------------------------------------------


def _run(command: list[str], what: str) -> None:
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0 or done.stderr.strip():
        raise NativeBuildError(f"{what} failed or warned:\n{' '.join(command)}\n{done.stderr}")


def compile_binary(sources: Path, out: Path, platform: str = "linux64", identifier: str = "the native FMU") -> Path:
    """Compile the C files of ``sources`` into the shared library ``out`` for ``platform``
    (``linux64`` with gcc, ``win64`` with MinGW-w64 gcc)."""
    if platform == "linux64":
        compiler = shutil.which("gcc")
        extra = ["-fPIC", "-fvisibility=hidden"]
        libs = ["-lm"]
    elif platform == "win64":
        compiler = shutil.which(MINGW_GCC)
        extra = ["-static-libgcc"]
        libs = []
    else:
        raise NativeBuildError(f"unknown platform {platform!r}: allowed linux64, win64")
    if compiler is None:
        name = "gcc" if platform == "linux64" else MINGW_GCC
        raise NativeBuildError(f"{name} was not found on PATH: it is needed for the {platform} binary of "
                               f"{identifier} (Debian: apt-get install "
                               f"{'gcc' if platform == 'linux64' else 'gcc-mingw-w64-x86-64'})")
    files = sorted(str(p) for p in sources.glob("*.c"))
    _run([compiler, *CFLAGS, *extra, "-I", str(sources), "-o", str(out), *files, *libs],
         f"compiling the {platform} binary of {identifier}")
    return out


def write_sources(spec: NativeFmu, folder: Path, model_description: bytes, guid: str) -> None:
    """The FMU's ``sources/``: every hand-written file and the generated table, side by side."""
    folder.mkdir(parents=True, exist_ok=True)
    names: set[str] = set()
    for path in spec.files():
        if path.name in names:
            raise NativeBuildError(f"{spec.identifier}: two source files named {path.name}")
        names.add(path.name)
        if not path.is_file():
            raise NativeBuildError(f"{spec.identifier}: {path.relative_to(REPO_ROOT)} does not exist")
        shutil.copy2(path, folder / path.name)
    header, source = variable_table(spec, model_description, guid)
    (folder / "sbw_variables.h").write_text(header, encoding="utf-8")
    (folder / "sbw_variables.c").write_text(source, encoding="utf-8")


# --- the native FMUs -----------------------------------------------------------------------------


def build_native_fmu(dest_dir: Path = Path("build/fmus"), python_fmu: Path | None = None,
                     platforms: Sequence[str] = ("linux64", "win64"), spec: NativeFmu = ESTIMATOR) -> Path:
    """Build ``<spec.identifier>.fmu`` into ``dest_dir`` from the C sources and the interface of
    ``python_fmu`` (default: the twin's FMU in ``dest_dir``).

    A platform whose compiler is missing is left out with a message (linux64 is required).
    Returns the FMU's path.
    """
    dest_dir = Path(dest_dir)
    python_fmu = Path(python_fmu) if python_fmu is not None else dest_dir / f"{spec.twin}.fmu"
    if not python_fmu.is_file():
        raise NativeBuildError(f"{python_fmu} does not exist: build the Python FMU first (make fmus)")
    with zipfile.ZipFile(python_fmu) as zf:
        python_md = zf.read("modelDescription.xml")
    guid = native_guid(spec, python_md)
    md = native_model_description(spec, python_md, guid)
    fmu = dest_dir / f"{spec.identifier}.fmu"
    with tempfile.TemporaryDirectory(prefix="sbw_native_") as tmp:
        stage = Path(tmp)
        write_sources(spec, stage / "sources", python_md, guid)
        for platform in platforms:
            suffix = ".so" if platform == "linux64" else ".dll"
            out = stage / "binaries" / platform / f"{spec.identifier}{suffix}"
            out.parent.mkdir(parents=True)
            try:
                compile_binary(stage / "sources", out, platform, f"{spec.identifier}.fmu")
            except NativeBuildError as exc:
                if platform == "linux64" or shutil.which(MINGW_GCC) is not None:
                    raise
                out.parent.rmdir()
                print(f"{spec.identifier}.fmu: no win64 binary: {exc}", file=sys.stderr)
        handle, tmp_name = tempfile.mkstemp(prefix=f".{fmu.name}.", suffix=".tmp", dir=dest_dir)
        os.close(handle)
        try:
            with zipfile.ZipFile(tmp_name, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("modelDescription.xml", md)
                for path in sorted(stage.rglob("*")):
                    if path.is_file():
                        zf.write(path, path.relative_to(stage).as_posix())
            os.chmod(tmp_name, 0o644)
            os.replace(tmp_name, fmu)
        except BaseException:
            Path(tmp_name).unlink(missing_ok=True)
            raise
    from fmu_src.builder.python_fmus import _validate

    _validate(fmu)
    if spec.extra_files is not None:
        for name, text in spec.extra_files(md).items():
            path = dest_dir / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text, encoding="utf-8")
    return fmu


def build_native_fmus(dest_dir: Path = Path("build/fmus"), platforms: Sequence[str] = ("linux64", "win64"),
                      only: Sequence[str] | None = None) -> list[Path]:
    """Build every native FMU of :data:`NATIVE_FMUS` (or those named in ``only``) whose twin's
    FMU is in ``dest_dir``; a missing twin is skipped with a message. Returns the FMU paths."""
    built = []
    for identifier, spec in NATIVE_FMUS.items():
        if only is not None and identifier not in only:
            continue
        if not (Path(dest_dir) / f"{spec.twin}.fmu").is_file():
            print(f"skipping {identifier}.fmu: its twin {spec.twin}.fmu is not in {dest_dir}")
            continue
        built.append(build_native_fmu(dest_dir, platforms=platforms, spec=spec))
    return built
