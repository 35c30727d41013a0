"""docs/fidelity.md cites our code as `path.py` `name` (line N[–M][, `snippet`]): those citations
must keep pointing at the named function or class (and the quoted snippet) as the code moves, or
the table that says which choice we follow stops being checkable. Drift went unnoticed twice."""
import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "dmc"
DOC = ROOT / "docs" / "fidelity.md"

# `file.py` sets the file for the citations after it in the same cell; `name` (line N[–M][, `snippet`])
# is one citation; a bare "line N" after a file (no name) is refused: it cannot be checked.
TOKEN = re.compile(r"(?P<bare>`[\w/]+\.py` lines? \d+)"
                   r"|`(?P<file>[\w/]+\.py)`"
                   r"|`(?P<name>[A-Za-z_][\w.]*)` \(lines? (?P<a>\d+)(?:[–-](?P<b>\d+))?(?:, `(?P<snip>[^`]+)`)?")


def ours_cells():
    """(row number, the 'ours (default)' cell) for each row of the table."""
    rows = [line for line in DOC.read_text().splitlines() if line.startswith("|")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    col = header.index("ours (default)")
    for line in rows[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        yield cells[0], cells[col]


def citations():
    out = []
    for row, cell in ours_cells():
        current = ""
        for m in TOKEN.finditer(cell):
            if m.group("bare"):
                out.append(pytest.param(row, None, m.group("bare"), 0, 0, None, id=f"row{row}-bare"))
            elif m.group("file"):
                current = m.group("file")
            else:
                a = int(m.group("a"))
                out.append(pytest.param(row, current, m.group("name"), a, int(m.group("b") or a), m.group("snip"),
                                        id=f"row{row}-{m.group('name')}"))
    return out


def defined_span(tree: ast.AST, dotted: str):
    """(first, last) line of the def/class `dotted` (e.g. 'Treatment.apply'), searched at any depth."""
    parts = dotted.split(".")
    nodes = [tree]
    for part in parts:
        found = [n for top in nodes for n in ast.walk(top)
                 if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and n.name == part]
        if not found:
            return None
        nodes = found
    return [(n.lineno, n.end_lineno) for n in nodes]


def test_the_table_cites_something():
    assert len(citations()) >= 10


@pytest.mark.parametrize("row,path,name,a,b,snip", citations())
def test_fidelity_citation_points_at_the_named_code(row, path, name, a, b, snip):
    assert path is not None, f"docs/fidelity.md row {row}: {name!r} names no function; write `file.py` `name` (line N)"
    assert path, f"docs/fidelity.md row {row}: `{name}` (line {a}) comes before any `file.py` in its cell"
    file = SRC / path
    assert file.exists(), f"docs/fidelity.md row {row}: {path} is not under src/dmc"
    text = file.read_text()
    lines = text.splitlines()
    assert 1 <= a <= b <= len(lines), f"docs/fidelity.md row {row}: {path} has {len(lines)} lines, cited {a}–{b}"
    spans = defined_span(ast.parse(text), name)
    if spans is not None:
        assert any(lo <= a and b <= hi for lo, hi in spans), (
            f"docs/fidelity.md row {row}: {path} lines {a}–{b} are not inside `{name}` (defined at {spans})")
    else:  # a field or a variable: the cited lines must mention it
        assert name.split(".")[-1] in "\n".join(lines[a - 1:b]), (
            f"docs/fidelity.md row {row}: {path} lines {a}–{b} do not mention `{name}`")
    if snip:
        head = snip.split("...")[0].strip()
        assert head in "\n".join(lines[a - 1:b]), f"docs/fidelity.md row {row}: `{snip}` is not on {path} line {a}–{b}"
