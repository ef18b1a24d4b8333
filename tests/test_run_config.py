"""config.yml is read without running code from it: nerfstudio's own configs load as yaml.Loader loads them,
anything else is refused with one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cropnerf_ns import plugin
from cropnerf_ns.export.loading import ExportError, inspect_run
from cropnerf_ns.export.run_config import UnsafeConfigError, read_run_config

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("preset", ["cropnerf", "cropnerf_big", "cropnerf_cpu"])
def test_every_preset_reads_back_as_nerfstudio_reads_it(tmp_path: Path, preset: str) -> None:
    config = getattr(plugin, preset).config
    config.pipeline.datamanager.data = Path("scene")
    path = tmp_path / "config.yml"
    path.write_text(yaml.dump(config))  # as nerfstudio's save_config writes it
    safe = read_run_config(path)
    assert safe == yaml.load(path.read_text(), Loader=yaml.Loader)
    assert yaml.dump(safe) == path.read_text()


PAYLOADS = {
    "apply": "!!python/object/apply:os.system ['touch {marker}']",
    "new": "!!python/object/new:os.system ['touch {marker}']",
    "apply inside a path": "!!python/object/apply:pathlib.PosixPath [!!python/object/apply:os.system ['touch {marker}']]",
    "a generic alias of eval": "!!python/object/apply:_operator.getitem [!!python/name:builtins.eval '', 'x']",
    "a name outside nerfstudio": "!!python/name:subprocess.call ''",
    "an object outside nerfstudio": "!!python/object:subprocess.Popen {{args: ['touch', '{marker}']}}",
}


@pytest.mark.parametrize("payload", PAYLOADS, ids=list(PAYLOADS))
def test_a_config_that_would_run_code_is_refused_before_it_runs(tmp_path: Path, payload: str) -> None:
    config = plugin.cropnerf_cpu.config
    marker = tmp_path / "ran"
    text = yaml.dump(config).replace(
        "method_name: cropnerf-cpu", "method_name: " + PAYLOADS[payload].format(marker=marker), 1
    )
    assert text != yaml.dump(config)
    path = tmp_path / "config.yml"
    path.write_text(text)
    with pytest.raises(UnsafeConfigError):
        read_run_config(path)
    with pytest.raises(ExportError, match=r"config\.yml: refused, as loading it could run code \(tag !!python/"):
        inspect_run(path)
    assert not marker.exists()


def test_ns_cropcount_refuses_it_in_one_line_and_runs_nothing(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    path = tmp_path / "config.yml"
    path.write_text(yaml.dump(plugin.cropnerf_cpu.config).replace(
        "method_name: cropnerf-cpu", f"method_name: !!python/object/apply:os.system ['touch {marker}']", 1
    ))
    result = subprocess.run(
        [str(BIN / "ns-cropcount"), "--load-config", str(path), "--output-dir", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode != 0
    errors = [line for line in (result.stdout + result.stderr).splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "refused, as loading it could run code" in errors[0], result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_a_missing_config_is_refused_before_nerfstudio_loads(tmp_path: Path) -> None:
    # nerfstudio and torch take 10 to 20 s to import on a small machine; a wrong path must not wait for them.
    probe = (
        "import sys\nfrom cropnerf_ns.export.loading import ExportError, inspect_run\n"
        f"try:\n    inspect_run({str(tmp_path / 'missing' / 'config.yml')!r})\n"
        "except ExportError as err:\n    print(err)\n"
        "print('nerfstudio' in sys.modules, 'torch' in sys.modules)\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    message, loaded = result.stdout.strip().splitlines()
    assert "config.yml: not found; give the config.yml of a run" in message
    assert loaded == "False False"


def test_ns_cropcount_refuses_a_missing_config_before_the_counts_imports(tmp_path: Path) -> None:
    missing = tmp_path / "outputs" / "none" / "config.yml"
    probe = (
        "import sys\nfrom cropnerf_ns.cli.entry import cropcount\n"
        f"sys.argv = ['ns-cropcount', '--load-config={missing}']\n"
        "try:\n    cropcount()\nexcept SystemExit as done:\n"
        "    print(done.code, [m for m in ('sklearn', 'open3d', 'torch', 'nerfstudio') if m in sys.modules])\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    lines = result.stdout.strip().splitlines()
    assert lines == [f"error: {missing}: not found; give the config.yml of a run"
                     " (outputs/<scene>/<method>/<time>/config.yml)", "1 []"], result.stdout + result.stderr
