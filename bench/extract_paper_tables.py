"""Extract the paper's Table 1 (gravity) and Table 5 (kinematic) into src/dmc/experiments/paper_tables.json.

    .venv/bin/python bench/extract_paper_tables.py [../shared/paper/DmC-paper.tex]

Run once; the JSON is committed so that `dmc report` can set our numbers beside the paper's
without the paper at hand. tests/test_report.py re-extracts it where ../shared exists.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

LABELS = {"tab:main_gravity": "gravity", "tab:main_kinematic": "kinematic"}
ROBOTS = {"Ant": "ant", "Half": "halfcheetah", "Hopp": "hopper", "Walker": "walker2d"}
QUALITY = {"m": "m", "me": "me", "mr": "mr", "e": "e", "medium": "m", "medium-expert": "me", "expert": "e",
           "medium-replay": "mr"}
CELL = re.compile(r"(-?\d+(?:\.\d+)?)\s*±\s*(\d+(?:\.\d+)?)")


def _strip(cell: str) -> str:
    return re.sub(r"\\(textbf|underline)\{([^}]*)\}", r"\2", cell).strip()


def extract(tex: str) -> dict:
    out = {}
    for block in re.findall(r"\\begin\{table\*?\}.*?\\end\{table\*?\}", tex, flags=re.S):
        label = re.search(r"\\label\{([^}]+)\}", block)
        if not label or label.group(1) not in LABELS:
            continue
        shift = LABELS[label.group(1)]
        header = re.search(r"\\multicolumn\{1\}\{c\}\{IQL\}.*?\\\\", block, flags=re.S).group(0)
        algos = [a.lower() for a in re.findall(r"\\multicolumn\{1\}\{c\|?\}\{([A-Za-z]+)\}", header)]
        tasks, totals = {}, {}
        for line in block.splitlines():
            cells = [c.strip() for c in line.replace("\\\\", "").replace("\\midrule", "").replace("\\bottomrule", "")
                     .split("&")]
            if len(cells) != 2 + len(algos):
                continue
            if cells[0].startswith("Total"):
                totals = {a: float(re.sub(r"[^\d.]", "", _strip(re.sub(r"\\multicolumn\{1\}\{c\}", "", c))))
                          for a, c in zip(algos, cells[2:])}
                continue
            m = re.fullmatch(r"(Ant|Half|Hopp|Walker)-(m|me|mr)", cells[0])
            if not m:
                continue
            task = f"{ROBOTS[m.group(1)]}-{shift}-{m.group(2)}-{QUALITY[cells[1]]}"
            row = {}
            for a, c in zip(algos, cells[2:]):
                v = CELL.search(_strip(c))
                row[a] = [float(v.group(1)), float(v.group(2))]
            tasks[task] = row
        out[shift] = {"label": label.group(1), "algos": algos, "tasks": tasks, "totals": totals}
    return out


def main() -> int:
    src = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parents[1] / ".." / "shared" / "paper" /
               "DmC-paper.tex")
    tables = extract(src.read_text())
    dest = Path(__file__).parents[1] / "src" / "dmc" / "experiments" / "paper_tables.json"
    doc = {"source": "DmC paper, Table 1 (tab:main_gravity) and Table 5 (tab:main_kinematic): normalized score "
                     "mean ± std over 5 seeds, 1M training steps", "tables": tables}
    dest.write_text(json.dumps(doc, indent=1) + "\n")
    print(dest, {k: len(v["tasks"]) for k, v in tables.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
