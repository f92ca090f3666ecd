"""`jaxflutter reproduce`: the paper's study on the built-in cases → a folder with a summary.

So far (linear FE core): the first six in-vacuo frequencies and both flutter boundaries of the
three cases, beside the paper's numbers where it gives them, written to `summary.md` and
`summary.json`.
"""

from __future__ import annotations

import json
from pathlib import Path

from tqdm import tqdm

from .cases import CASES, load_case

#: The paper's bare-panel figures (λ_cr of the bare isotropic panel; the composite λ_cr values
#: in the paper, 243/275/480, are with piezo patches on and come with the control issues).
PAPER = {
    "isotropic-ss": {"lambda_cr": 512.0},
    "composite-clamped": {},
    "composite-clamped-yaw": {},
}


def reproduce(out: Path, *, quick: bool = False, all_cases: bool = False) -> dict:
    """Run the study and write `summary.md` and `summary.json` into `out`; returns the rows.

    `quick` uses 8 × 8 meshes; otherwise each case's own (12 × 12). All three cases run in
    either mode (the linear study is cheap); `all_cases` is reserved for the nonlinear studies.
    """
    from .cli import flutter_report

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    runs = [(name, None) for name in CASES] + [("composite-clamped-yaw", -60.0)]
    for name, yaw in tqdm(runs, desc="flutter boundaries", unit="case"):
        case = load_case(name)
        if quick:
            case = case.replace(mesh=(8, 8))
        if yaw is not None:
            case = case.replace(yaw=yaw)
        rows.append(flutter_report(case))
    (out / "summary.json").write_text(json.dumps(rows, indent=2))
    lines = [
        "# jaxflutter reproduce — summary",
        "",
        f"Mode: {'quick (8 × 8 meshes)' if quick else 'default (each case its own mesh)'}.",
        "Boundaries concern the 12 lowest aeroelastic modes (see `jaxflutter.flutter`).",
        "Yaw Λ is measured from x toward y, the same sense as the ply angles.",
        "",
        "| case | mesh | yaw (deg) | C_a | λ_coalescence (modes) | ω_coal (rad/s) | λ_cr (modes) "
        "| paper λ_cr (bare) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        i = r["inputs"]
        paper = PAPER.get(r["case"], {}).get("lambda_cr") if i["yaw"] >= 0 else None
        lines.append(
            f"| {r['case']} | {i['mesh'][0]}×{i['mesh'][1]} | {i['yaw']:g} | {i['ca']:g} | "
            f"{r['lambda_coalescence']:.2f} {tuple(r['coalescence_modes'])} | "
            f"{r['coalescence_omega_rad_s']:.2f} | {r['lambda_cr']:.2f} "
            f"{tuple(r['cr_modes'])} | {paper if paper is not None else '—'} |")
    lines += ["", "## In-vacuo frequencies (rad/s)", "",
              "| case | ω1 | ω2 | ω3 | ω4 | ω5 | ω6 |", "| --- |" + " --- |" * 6]
    seen = set()
    for r in rows:
        if r["case"] in seen:
            continue
        seen.add(r["case"])
        lines.append(f"| {r['case']} | " + " | ".join(f"{w:.2f}" for w in
                                                        r["frequencies_rad_s"]) + " |")
    lines += ["", "The paper's composite λ_cr (243 PZT5A, 275 MFC, 480 MFC at Λ = 60°) are with "
              "piezo patches on; they come with the piezo and placement work."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'summary.md'}")
    return {"rows": rows}
