"""The docs site's generated references cannot drift from the code: docs/reference/config.md and
cli.md must be exactly what docs/gen_reference.py writes from offboard/config/schema.py's SCHEMA and
offboard_cli.build_parser() (regenerate with `python docs/gen_reference.py`)."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _gen():
    spec = importlib.util.spec_from_file_location("gen_reference", ROOT / "docs" / "gen_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", ["config.md", "cli.md"])
def test_committed_reference_is_what_the_code_generates(name):
    pages = {path.name: text for path, text in _gen().pages().items()}
    committed = (ROOT / "docs" / "reference" / name).read_text()
    assert committed == pages[name], f"docs/reference/{name} is stale: run python docs/gen_reference.py"


def test_config_reference_holds_every_schema_key():
    from offboard.config.schema import SCHEMA

    text = _gen().config_page()
    for section, keys in SCHEMA.items():
        assert f"## `[{section}]`" in text
        for name in keys:
            assert f"| `{name}` |" in text, f"[{section}] {name} missing"


def test_cli_reference_holds_every_command_and_option():
    from offboard_cli import build_parser

    gen = _gen()
    text = gen.cli_page()
    for name, sub in gen._subcommands(build_parser()).items():
        assert f"## `offboard {name}`" in text
        for action in sub._actions:
            for flag in action.option_strings:
                assert flag in text, f"offboard {name} {flag} missing"


def test_check_mode_fails_on_a_stale_page(tmp_path, monkeypatch):
    gen = _gen()
    monkeypatch.setattr(gen, "OUT", tmp_path)
    assert gen.main([]) == 0 and gen.main(["--check"]) == 0
    (tmp_path / "cli.md").write_text("# stale\n")
    assert gen.main(["--check"]) == 1


def test_check_mode_runs_as_a_script():
    done = subprocess.run([sys.executable, str(ROOT / "docs" / "gen_reference.py"), "--check"], capture_output=True)
    assert done.returncode == 0, done.stderr.decode()
