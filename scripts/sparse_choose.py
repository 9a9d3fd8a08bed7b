"""Apply the sparse-reward study's calibration rule (docs/experiments.md, "Sparse and delayed rewards").

    python scripts/sparse_choose.py runs/sparse/calib/ENV --env ENV [--write]

Reads every job under the folder (its ``.hydra/overrides.yaml`` and ``metrics.csv``), scores each
setting by its AUC (each seed's mean return over its episodes, averaged over the seeds), prints the
table, and with ``--write`` writes ``studies/sparse/calib_ENV.csv`` and the chosen settings to
``studies/sparse/choice_ENV.env`` (the introspective setting and the SIL weight with the highest AUC).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import yaml

KEYS = ("shaping", "shaping.mode", "shaping.q_floor", "shaping.rho", "similarity.sigma", "agent.sil_weight")


def jobs(root: Path):
    for m in sorted(root.rglob("metrics.csv")):
        over = dict(o.split("=", 1) for o in yaml.safe_load((m.parent / ".hydra" / "overrides.yaml").read_text()))
        with m.open() as f:
            rows = list(csv.DictReader(f))
        by_seed: dict[int, list[float]] = {}
        for r in rows:
            by_seed.setdefault(int(r["seed"]), []).append(float(r["return"]))
        lengths = {len(v) for v in by_seed.values()}
        yield {k: over.get(k, "") for k in KEYS}, {s: float(np.mean(v)) for s, v in by_seed.items()}, lengths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("--env", required=True)
    ap.add_argument("--write", action="store_true")
    a = ap.parse_args(argv)
    if not a.root.is_dir():
        print(f"sparse_choose.py: no folder {a.root}", file=sys.stderr)
        return 2
    table = []
    for setting, auc, lengths in jobs(a.root):
        table.append({**setting, "seeds": len(auc), "episodes": "/".join(map(str, sorted(lengths))),
                      "auc_mean": float(np.mean(list(auc.values()))),
                      "auc_std": float(np.std(list(auc.values()), ddof=1)) if len(auc) > 1 else 0.0})
    if not table:
        print(f"sparse_choose.py: no jobs under {a.root}", file=sys.stderr)
        return 2
    table.sort(key=lambda r: -r["auc_mean"])
    for r in table:
        print(f"{r['auc_mean']:9.2f} ± {r['auc_std']:6.2f}  n={r['seeds']:2d} ep={r['episodes']:>5}  "
              + " ".join(f"{k}={r[k]}" for k in KEYS if r[k]))
    intro = [r for r in table if r["shaping"] == "introspective"]
    sil = [r for r in table if r["agent.sil_weight"] not in ("", "0", "0.0")]
    if a.write:
        out = Path("studies/sparse")
        out.mkdir(parents=True, exist_ok=True)
        with (out / f"calib_{a.env}.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
        if not intro or not sil:
            print("sparse_choose.py: need both introspective and SIL jobs to choose", file=sys.stderr)
            return 2
        best, best_sil = intro[0], sil[0]
        (out / f"choice_{a.env}.env").write_text(
            f"# chosen on calibration seeds by scripts/sparse_choose.py (highest mean AUC)\n"
            f"MODE={best['shaping.mode']}\nFLOOR={best['shaping.q_floor']}\nRHO={best['shaping.rho']}\n"
            f"SIGMA='{best['similarity.sigma']}'\nSIL={best_sil['agent.sil_weight']}\n")
        print(f"wrote {out}/calib_{a.env}.csv and {out}/choice_{a.env}.env")
    return 0


if __name__ == "__main__":
    sys.exit(main())
