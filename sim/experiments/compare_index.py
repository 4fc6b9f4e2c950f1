"""The index of the comparison reports in one folder (docs/compare/README.md): each
scenario's command, its errors after forming per controller, and the controllers that do
not apply to it, with the reason its report gives.

    python -m sim.experiments.compare_index DIR
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

from sim.experiments.compare import LABELS, NOT_RUN


def _number(v: str, spec: str) -> str:
    return "—" if v in ("", "None") else format(float(v), spec)


def index(folder: Path) -> str:
    """The index's Markdown: one section per report folder under `folder`."""
    lines = [
        "# Controllers compared on the shipped scenarios",
        "",
        "Made by `docs/compare/make`, one `flotilla compare` per scenario (the command is "
        "in each report). Errors after forming: from the first time the largest path "
        'error stays below 1 m (docs/design.md, "Comparing controllers").',
        "",
    ]
    for report in sorted(folder.glob("*/report.md")):
        name, text = report.parent.name, report.read_text()
        made = re.search(r"Made with `([^`]*)`", text)
        with (report.parent / "results.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        lines += [f"## [{name}]({name}/report.md)", ""]
        if made:
            lines += [f"`{made.group(1)}`", ""]
        lines += [
            "| controller | formed at (s) | RMS path error after (m) | max path error, "
            "last quarter (m) | barycenter off the path, max after (m) | verdict |",
            "|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {LABELS[r['controller']]} | {_number(r['time_to_form_s'], '.1f')} | "
                f"{_number(r['rms_path_error_after_m'], '.3g')} | "
                f"{_number(r['max_path_error_last_quarter_m'], '.3g')} | "
                f"{_number(r['max_barycenter_cross_track_after_m'], '.3g')} | {r['verdict']} |"
            )
        lines.append("")
        for r in rows:
            if r["verdict_rule"]:
                lines += [f"{LABELS[r['controller']]}: {r['verdict']}, {r['verdict_rule']}.", ""]
        for para in text.split("\n\n"):
            if para.startswith(NOT_RUN):
                lines += [para, ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir", type=Path)
    args = p.parse_args(argv)
    (args.dir / "README.md").write_text(index(args.dir))
    print(f"wrote {args.dir / 'README.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
