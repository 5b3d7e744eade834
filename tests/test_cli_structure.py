"""The CLI and its core commands do not import each other both ways (issue #13): the
commands use small shared modules (`urtune.cliio`, `urtune.interrupts`) instead."""

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "urtune"


def _imports(path: Path) -> set[str]:
    """Every module `path` imports, at top level or inside a function, as absolute names."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = ("urtune." + (node.module or "")) if node.level else (node.module or "")
            out.add(base.rstrip("."))
            if node.module is None or node.level and not node.module:
                out.update(f"urtune.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_commands_never_import_the_cli():
    assert "urtune.cli" not in _imports(CORE / "commands.py")


def test_the_shared_modules_import_neither():
    for name in ("cliio.py", "interrupts.py"):
        got = _imports(CORE / name)
        assert not got & {"urtune.cli", "urtune.commands"}, (name, got)


def test_the_old_names_still_work():
    from urtune import cli, cliio, interrupts

    assert cli.dump_json is cliio.dump_json and cli.interrupted_by is interrupts.interrupted_by
