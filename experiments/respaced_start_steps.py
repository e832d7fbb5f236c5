"""Where the detector starts guidance on a respaced chain, against the paper's 256-step chain on the same problems.

A respaced chain of S steps (`GuidanceConfig.sample_steps`, `diffusion.respace`) asks the model at timesteps
tau_1 < ... < tau_S spread over 1..T, so its start step s (guidance at chain steps <= s) is the model timestep
tau_s. For each --chain folder (an evaluation folder of a respaced variant: FOLDER/<set>/ with evaluate's records
and run.json, whose planner record holds guidance.sample_steps) the problems it shares with --default (matched by
digest) are compared: the start as a model timestep on both chains, its difference (positive: the respaced chain
starts guidance at a noisier level, so it guides over more of the noise levels), and success on each chain, per
scene type and split by whether the respaced chain started earlier, at about the same level (within one of its
own steps, T / S model steps) or later. Writes OUT/respaced_start_steps.{json,md,png}.

  python experiments/respaced_start_steps.py --sets both,hybrid \
      --default "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
      --chain "experiments/results/steps_h200_s30_v2_20261224/dynamic+rad+steps:32~w=0.008333~gamma=0.4305~epsilon_rel=0.04" \
      --chain "experiments/results/steps_h200_s30_v2_20261224/dynamic+rad+steps:64~w=0.008333~gamma=0.6561~epsilon_rel=0.02" \
      --out experiments/results/respaced_start_steps_s32
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import paired_compare  # the same folder: records by digest, McNemar

from socdiff_jax.provenance import provenance

SCENES = ("tabletop", "cubby", "merged_cubby", "dresser")
CRITERION = "success_paper"


def chain_taus(T: int, S: int) -> np.ndarray:
    """(S,) model timesteps of a respaced chain's steps 1..S (`diffusion.respace`'s tau, without a schedule)."""
    if not 2 <= S <= T:
        raise ValueError(f"chain steps must lie in [2, T = {T}], got {S}")
    return np.arange(1, T + 1) if S == T else np.round(np.linspace(1, T, S)).astype(int)


def model_step(start: int | None, taus: np.ndarray) -> int:
    """A chain's start step (guidance at chain steps <= start; 0: never) as a model timestep (0: never)."""
    s = int(start or 0)
    return int(taus[s - 1]) if s > 0 else 0


def chain_steps(folder: pathlib.Path, default_T: int) -> tuple[int, int]:
    """(T, S) of an evaluation folder from its run.json planner record (S = T for the default chain)."""
    run = json.loads((folder / "run.json").read_text()) if (folder / "run.json").is_file() else {}
    T = int(run.get("meta", {}).get("T", default_T))
    S = int(run.get("planner", {}).get("guidance.sample_steps", 0) or T)
    return T, S


def chain_label(folder: pathlib.Path, S: int) -> str:
    """The row label, e.g. "32 steps, eps_rel 0.04": the chain's length and its detector threshold (run.json), so
    that two folders of one length read apart."""
    run = json.loads((folder / "run.json").read_text()) if (folder / "run.json").is_file() else {}
    eps = run.get("planner", {}).get("guidance.epsilon_rel")
    return f"{S} steps" + ("" if eps is None else f", eps_rel {eps:g}")


def _pct(xs) -> float | None:
    xs = list(xs)
    return 100.0 * sum(bool(x) for x in xs) / len(xs) if xs else None


def compare(default_recs: dict, chain_recs: dict, T: int, S: int) -> dict:
    """The paired comparison of one set: overall and per scene type, and by the start's shift."""
    taus = chain_taus(T, S)
    common = sorted(set(default_recs) & set(chain_recs))
    rows = []
    for d in common:
        a, b = default_recs[d], chain_recs[d]
        s_def, s_chain = model_step(a.get("start_step"), np.arange(1, T + 1)), model_step(b.get("start_step"), taus)
        rows.append({"scene": a["scene_type"], "default": s_def, "chain": s_chain, "diff": s_chain - s_def,
                     "ok_default": bool(a[CRITERION]), "ok_chain": bool(b[CRITERION])})
    tol = T / S  # one respaced step, in model steps

    def summary(sel: list[dict]) -> dict:
        if not sel:
            return {"n": 0}
        diff = np.array([r["diff"] for r in sel], float)
        only_d = sum(r["ok_default"] and not r["ok_chain"] for r in sel)
        only_c = sum(r["ok_chain"] and not r["ok_default"] for r in sel)
        groups = {"earlier": diff > tol, "same": np.abs(diff) <= tol, "later": diff < -tol}
        return {"n": len(sel), "median_start_default": float(np.median([r["default"] for r in sel])),
                "median_start_chain": float(np.median([r["chain"] for r in sel])),
                "median_diff": float(np.median(diff)), "mean_diff": float(np.mean(diff)),
                "success_default_pct": _pct(r["ok_default"] for r in sel),
                "success_chain_pct": _pct(r["ok_chain"] for r in sel),
                "only_default": only_d, "only_chain": only_c, "mcnemar_p": paired_compare.mcnemar_p(only_d, only_c),
                "by_shift": {g: {"n": int(m.sum()),
                                 "success_default_pct": _pct(r["ok_default"] for r, k in zip(sel, m) if k),
                                 "success_chain_pct": _pct(r["ok_chain"] for r, k in zip(sel, m) if k)}
                             for g, m in groups.items()}}

    return {"T": T, "S": S, "tolerance_model_steps": tol, "overall": summary(rows),
            "scenes": {sc: summary([r for r in rows if r["scene"] == sc]) for sc in SCENES},
            "points": [[r["scene"], r["default"], r["chain"], int(r["ok_default"]), int(r["ok_chain"])] for r in rows]}


def _fmt(x, nd=1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def markdown(res: dict) -> str:
    intro = (f"Default: `{res['default']}`. Start steps as model timesteps (T = {res['T']}); diff = respaced - "
             "default (positive: guidance from a noisier level). Success: the paper's criterion. Shift groups: the "
             "respaced start earlier / within one of its steps / later.")
    header = ("| chain | set | scene | n | median start default | median start respaced | median diff | success "
              "default % | success respaced % | discordant (default / respaced) | p | earlier: n, default %, "
              "respaced % | same | later |")
    out = ["# Guidance start on respaced chains against the 256-step chain (paired by digest)", "", intro, ""]
    out += [header, "|" + "---|" * 15]
    for c in res["chains"]:
        for set_name, r in c["sets"].items():
            for label, s in [("all", r["overall"])] + list(r["scenes"].items()):
                if not s.get("n"):
                    continue
                shift = [f"{s['by_shift'][g]['n']}, {_fmt(s['by_shift'][g]['success_default_pct'])}, "
                         f"{_fmt(s['by_shift'][g]['success_chain_pct'])}" for g in ("earlier", "same", "later")]
                out.append(f"| {r.get('label', str(r['S']) + ' steps')} | {set_name} | {label} | {s['n']} | {_fmt(s['median_start_default'], 0)} | "
                           f"{_fmt(s['median_start_chain'], 0)} | {_fmt(s['median_diff'], 0)} | "
                           f"{_fmt(s['success_default_pct'])} | {_fmt(s['success_chain_pct'])} | "
                           f"{s['only_default']} / {s['only_chain']} | {s['mcnemar_p']:.2f} | " + " | ".join(shift) + " |")
    out += ["", f"Card: {res['provenance'].get('card')}; commit {res['provenance'].get('commit')}; "
            f"date {res['provenance'].get('date')}. Folders: " + ", ".join(f"`{c['folder']}`" for c in res["chains"])]
    return "\n".join(out) + "\n"


def figure(res: dict, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(c, s, r) for c in res["chains"] for s, r in c["sets"].items()]
    fig, axes = plt.subplots(2, len(panels), figsize=(4.2 * len(panels), 8.0), squeeze=False)
    colors = dict(zip(SCENES, ("tab:blue", "tab:orange", "tab:green", "tab:red")))
    T = res["T"]
    rng = np.random.default_rng(0)
    for j, (c, set_name, r) in enumerate(panels):
        ax = axes[0, j]
        pts = r["points"]
        for sc in SCENES:
            p = np.array([[q[1], q[2]] for q in pts if q[0] == sc], float)
            if len(p):
                ax.scatter(p[:, 0] + rng.uniform(-0.4, 0.4, len(p)), p[:, 1], s=5, alpha=0.35, color=colors[sc],
                           label=sc)
        ax.plot([0, T], [0, T], color="k", lw=0.8)
        lo = min((q[1] for q in pts if q[1] > 0), default=0)
        ax.set_xlim(max(0, lo - 10), T + 4)  # the 256-step chain's starts sit in a narrow band near T
        ax.set_xlabel("start on the 256-step chain (model step)")
        ax.set_ylabel(f"start on the {r['S']}-step chain (model step)")
        ax.set_title(f"{r.get('label', str(r['S']) + ' steps')}, {set_name} (n {r['overall']['n']})", fontsize=9)
        ax.legend(fontsize=7, markerscale=2)
        ax = axes[1, j]
        bins = np.linspace(-T / 2, T / 2, 41)
        for sc in SCENES:
            d = [q[2] - q[1] for q in pts if q[0] == sc]
            if d:
                ax.hist(np.clip(d, bins[0], bins[-1]), bins=bins, histtype="step", color=colors[sc],
                        label=f"{sc}: median {np.median(d):.0f}", density=True)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel("respaced - 256-step start (model steps; + is noisier)")
        ax.legend(fontsize=7)
    fig.suptitle("Guidance start on respaced chains, paired with the 256-step chain on the same problems",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--default", required=True, help="the 256-step chain's variant folder")
    ap.add_argument("--chain", action="append", required=True, help="a respaced variant folder (repeat)")
    ap.add_argument("--sets", default="both,hybrid",
                    help="comma list of sets to compare; a chain folder without one of them skips it")
    ap.add_argument("--T", type=int, default=256, help="the model's T where run.json does not say")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    sets = [s for s in a.sets.split(",") if s]
    if not sets:
        ap.error("--sets: give at least one set")
    res = {"default": a.default, "T": a.T, "chains": [], "provenance": provenance()}
    for folder in a.chain:
        c = {"folder": folder, "sets": {}}
        held = [s for s in sets if (pathlib.Path(folder) / s).is_dir()]
        if not held:
            raise SystemExit(f"error: {folder}: holds none of the sets {', '.join(sets)}")
        if len(held) < len(sets):
            print(f"{folder}: skips {', '.join(s for s in sets if s not in held)} (not evaluated there)",
                  file=sys.stderr)
        for set_name in held:
            (rd, rc), _ = paired_compare.common_records([a.default, folder], set_name, f"{folder} on {set_name}")
            T, S = chain_steps(pathlib.Path(folder) / set_name, a.T)
            if S == T:
                raise SystemExit(f"error: {folder}/{set_name}: its run.json names no respaced chain "
                                 "(guidance.sample_steps)")
            res["T"] = T
            c["sets"][set_name] = compare(rd, rc, T, S)
            c["sets"][set_name]["label"] = chain_label(pathlib.Path(folder) / set_name, S)
        res["chains"].append(c)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "respaced_start_steps.json").write_text(json.dumps(res, indent=1))
    (out / "respaced_start_steps.md").write_text(markdown(res))
    figure(res, out / "respaced_start_steps.png")
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
