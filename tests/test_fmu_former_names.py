"""fmu_src by role (runtime/, models/, native/, builder/): the modules' former names of the flat
folder still import, as the modules now in their place, and a model script written against
them still builds into an FMU that runs."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

import fmu_src

REPO = Path(__file__).resolve().parents[1]


def _python(code: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter (no module imported yet, warnings shown once each)."""
    return subprocess.run([sys.executable, "-W", "always::DeprecationWarning", "-c", textwrap.dedent(code)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)


def test_every_former_name_is_the_module_now_in_its_place_with_a_deprecation_warning() -> None:
    done = _python("""
        import importlib
        from fmu_src import MOVED
        for former, current in MOVED.items():
            old = importlib.import_module(f"fmu_src.{former}")
            assert old is importlib.import_module(f"fmu_src.{current}"), former
        from fmu_src.slave_base import SbwSlave
        from fmu_src.runtime.slave_base import SbwSlave as Current
        assert SbwSlave is Current
        print("ok")
    """)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "ok\n"
    for former, current in fmu_src.MOVED.items():
        assert f"DeprecationWarning: fmu_src.{former} is now fmu_src.{current}" in done.stderr
    assert all((REPO / "fmu_src" / f"{current.replace('.', '/')}.py").is_file() for current in fmu_src.MOVED.values())
    assert not any((REPO / "fmu_src" / f"{former}.py").exists() for former in fmu_src.MOVED)


def test_the_split_module_says_where_its_names_went_and_other_names_stay_unknown() -> None:
    with pytest.raises(ModuleNotFoundError, match=r"fmu_src\.native_fmu was split: its names are in "
                                                  r"fmu_src\.native\.specs .*fmu_src\.builder\.native_fmus"):
        import fmu_src.native_fmu  # noqa: F401
    with pytest.raises(ModuleNotFoundError, match=r"^No module named 'fmu_src\.no_such_module'$"):
        import fmu_src.no_such_module  # noqa: F401


def test_the_finder_is_installed_once_per_process() -> None:
    done = _python("""
        import importlib, sys
        import fmu_src
        for name in [n for n in sys.modules if n == "fmu_src" or n.startswith("fmu_src.")]:
            del sys.modules[name]  # as a second FMU of the process imports its own copy
        importlib.import_module("fmu_src")
        print(sum(getattr(f, "package", None) == "fmu_src" for f in sys.meta_path))
    """)
    assert done.stdout == "1\n", done.stderr


def test_a_model_script_written_against_a_former_name_builds_and_runs(tmp_path: Path) -> None:
    from fmu_src.builder.python_fmus import build_fmu

    script = tmp_path / "former_names.py"
    script.write_text(textwrap.dedent('''
        from pythonfmu.default_experiment import DefaultExperiment

        from fmu_src.slave_base import SbwSlave


        class FormerNames(SbwSlave):
            description = "Test model: written against fmu_src.slave_base"
            default_experiment = DefaultExperiment(start_time=0.0, stop_time=0.1, step_size=0.01)

            def define_variables(self) -> None:
                self.add_output("y", 2.5, "1", "a constant")

            def initialize_model(self) -> None:
                pass

            def step_model(self, current_time: float, step_size: float) -> None:
                self.y = 2.5
    '''), encoding="utf-8")
    with pytest.warns(DeprecationWarning):  # (the build imports the script)
        fmu = build_fmu(script, tmp_path / "fmus")
    with zipfile.ZipFile(fmu) as zf:
        bundled = set(zf.namelist())
    assert {"resources/fmu_src/__init__.py", "resources/fmu_src/runtime/__init__.py",
            "resources/fmu_src/runtime/slave_base.py", "resources/fmu_src/runtime/pythonfmu_070.py"} <= bundled
    assert not any(name.startswith("resources/fmu_src/models/") for name in bundled)
    done = _python(f"""
        import fmpy
        result = fmpy.simulate_fmu({str(fmu)!r})
        print(result["y"][-1], len(result))
    """)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "2.5 11\n"
