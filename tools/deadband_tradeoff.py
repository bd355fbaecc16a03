"""The deadband's trade-off over the seven robots (issue 22): the insertion's time above 6 N against the rest bench's
worst excursion, for the fixed rest deadband (before issue 22) and the uncertainty one, at several gains.

Each robot runs its own committed model: the default robot the compiled-in one, each perturbed robot
models/perturbed/NAME. The fixed rest deadband is the blob's own (its header's λ, the uncertainty deadband's
ceiling), given with --lambda; the uncertainty deadband is the model's λ of each tick. Results are kept in
OUT/tradeoff.json as they come, so a stopped run goes on where it stopped; OUT/tradeoff.png is drawn from them.

    python tools/deadband_tradeoff.py --out docs/figures/tradeoff [--beta 5 10] [--insertion-seeds 3]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from host.experiments import paper as E  # noqa: E402
from host.experiments.rest import THRESHOLD_MM, RestCase, run_cases  # noqa: E402
from host.fixedpoint import blob as wb  # noqa: E402

PERTURBED = ("slow_servo", "noisy", "damped", "soft", "sticky", "stiff")
METHODS = ("rest", "uncertainty")
PAPER_6N_S = E.PAPER["insertion"]["seconds_above_N"]["6"]


def robots() -> list[tuple[str, str | None, Path]]:
    """(name, robot config, blob) of every robot."""
    out = [("default", None, ROOT / "firmware" / "weights" / "weights.bin")]
    for name in PERTURBED:
        out.append((name, str(ROOT / "host" / "sim" / "presets" / "perturbed" / f"{name}.toml"),
                    ROOT / "models" / "perturbed" / name / "weights.bin"))
    return out


def measure(name, config, blob_path, method, beta, insertion_seeds, rest_seeds, rest_minutes, jobs, program) -> dict:
    blob = blob_path.read_bytes()
    fixed = [v / 1e3 for v in wb.check(blob).lambda_mN]
    lam = fixed if method == "rest" else None
    ins = E.run("insertion", None, insertion_seeds, blob=blob, robot_config=config, program=program, beta=beta,
                lambda_N=lam)
    compliant = ins["figures"]["compliant"]
    case = RestCase(name, config, blob, str(blob_path.relative_to(ROOT)))
    rest = run_cases([case], rest_seeds, rest_minutes, lambda_N=lam or (0.0, 0.0, 0.0), jobs=jobs, beta=beta,
                     program=program)[0]
    return {"robot": name, "method": method, "beta": beta, "fixed_lambda_N": fixed,
            "insertion_seconds_above_N": {k: compliant["seconds_above_N"][k]["mean"] for k in ("6", "7", "8")},
            "insertion_seconds_above_6N_spread": compliant["seconds_above_N"]["6"],
            "insertion_max_contact_N": compliant["max_contact_N"]["mean"],
            "insertion_seeds": list(insertion_seeds),
            "rest_worst_excursion_mm": rest["worst_max_excursion_mm"],
            "rest_median_excursion_mm": rest["median_max_excursion_mm"], "rest_passed": rest["passed"],
            "rest_seeds": list(rest_seeds), "rest_minutes": rest_minutes}


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    betas = sorted({r["beta"] for r in rows})
    colours = dict(zip(betas, ("tab:blue", "tab:orange", "tab:green", "tab:red")))
    markers = {"rest": "s", "uncertainty": "o"}
    for r in rows:
        x = max(r["rest_worst_excursion_mm"], 1e-3)
        ax.scatter(x, r["insertion_seconds_above_N"]["6"], c=colours[r["beta"]], marker=markers[r["method"]],
                   s=36, edgecolors="k", linewidths=0.4)
        ax.annotate(r["robot"], (x, r["insertion_seconds_above_N"]["6"]), fontsize=6, xytext=(3, 2),
                    textcoords="offset points")
    ax.axvline(THRESHOLD_MM, color="k", ls="--", lw=1)
    ax.axhline(PAPER_6N_S, color="k", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("rest bench: worst cable excursion in 10 min (mm, log)")
    ax.set_ylabel("insertion: time above 6 N per insertion (s)")
    for b in betas:
        ax.scatter([], [], c=colours[b], marker="o", label=f"β = {b:g} mm/s per N")
    for m, mk in markers.items():
        ax.scatter([], [], c="w", edgecolors="k", marker=mk, label=f"{m} deadband")
    ax.plot([], [], "k--", lw=1, label=f"rest criterion {THRESHOLD_MM} mm")
    ax.plot([], [], "k:", lw=1, label=f"paper {PAPER_6N_S} s")
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("Sensitive or still: each point one robot on its own model", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/tradeoff")
    ap.add_argument("--beta", type=float, nargs="+", default=[5.0, 10.0])
    ap.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    ap.add_argument("--robots", nargs="+", default=None, help="only these robots")
    ap.add_argument("--insertion-seeds", type=int, default=3)
    ap.add_argument("--rest-seeds", type=int, default=6)
    ap.add_argument("--rest-minutes", type=float, default=10.0)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = out / "tradeoff.json"
    rows = json.loads(store.read_text())["rows"] if store.exists() else []
    from host.firmware.pio import build

    program = build("native")
    for name, config, blob in robots():
        if args.robots and name not in args.robots:
            continue
        for method in args.methods:
            for beta in args.beta:
                if any(r["robot"] == name and r["method"] == method and r["beta"] == beta for r in rows):
                    continue
                row = measure(name, config, blob, method, beta, range(args.insertion_seeds),
                              range(args.rest_seeds), args.rest_minutes, args.jobs, program)
                rows.append(row)
                print(f"{name:<11} {method:<12} beta {beta:>4g}: above 6/7/8 N "
                      + "/".join(f"{v:.2f}" for v in row["insertion_seconds_above_N"].values())
                      + f" s, max {row['insertion_max_contact_N']:.1f} N; rest worst "
                      f"{row['rest_worst_excursion_mm']:.3f} mm", flush=True)
                store.write_text(json.dumps({"criterion_mm": THRESHOLD_MM, "paper_seconds_above_6N": PAPER_6N_S,
                                             "rows": rows}, indent=1) + "\n")
    plot(rows, out / "tradeoff.png")
    print(f"wrote {store} and {out / 'tradeoff.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
