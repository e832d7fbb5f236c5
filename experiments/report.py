"""Write the README's results section from the saved result files (never typed by hand).

Reads experiments/results/eval_*/<set>/summary.json, experiments/results/training/*,
benchmarks/results/*_gpu_*.json and the pilot test sets' card; writes
experiments/results/summary.md and replaces the block between the RESULTS markers in README.md.
Usage: python experiments/report.py
"""
from __future__ import annotations

import gzip
import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
RES = ROOT / "experiments" / "results"
BENCH = ROOT / "benchmarks" / "results"
START, END = "<!-- RESULTS START (experiments/report.py) -->", "<!-- RESULTS END -->"
GLANCE_START, GLANCE_END = "<!-- GLANCE START (experiments/report.py) -->", "<!-- GLANCE END -->"
#: The seed paper's Table 1 row for its method (labelled as the paper's wherever shown).
PAPER = {"global": 94.22, "both": 96.88, "hybrid": 96.66}


def _load(path):
    p = pathlib.Path(path)
    return json.loads(gzip.decompress(p.read_bytes()) if p.suffix == ".gz" else p.read_bytes())


def _set_version(meta: dict) -> str:
    """v2, v1 or pilot: the test sets an evaluation's meta names (the earliest runs, whose set files lay elsewhere,
    planned the pilot sets)."""
    f = str(meta.get("set_file", ""))
    return next((v for v in ("v2", "v1") if f"/{v}/" in f), "pilot")


def _set_label(meta: dict) -> str:
    return {"v2": "the v2 sets in `data/testsets/v2/` (1,800 problems each, under \"The v2 test sets\")",
            "v1": "the v1 sets in `data/testsets/v1/` (sizes under \"The v1 test sets\")",
            "pilot": "the pilot sets in `data/testsets/pilot/`"}[_set_version(meta)]


#: An evaluation folder whose sets all have fewer problems than this is shown after the others, marked small.
SMALL_N = 30
#: Evaluation folders the README shows in full (the newest headline first); the rest get one row each there, and all
#: of them their whole tables in experiments/results/summary.md.
README_EVALS = 1
# eval_sets.py's folder for the default planner (since session 18), then the literal reading's; a folder holding
# neither is read in the one-variant layout (<set>/summary.json)
EVAL_VARIANTS = (("dynamic+rad~w=0.008333", ("the default planner (`dynamic+rad+w:0.008333`: dynamic start, guidance "
                                              "on the predicted trajectory, step in radians, w = 0.1 / 12)")),
                 ("dynamic", ("the literal reading (`dynamic`: dynamic start, guidance on the predicted trajectory, "
                              "step in model space, w = 0.1)")))


def eval_run(folder: pathlib.Path) -> tuple[pathlib.Path, str]:
    """The variant folder an evaluation folder's headline rows come from, and its description."""
    for name, what in EVAL_VARIANTS:
        if (folder / name).is_dir():
            return folder / name, what
    return folder, "dynamic start, guidance on the predicted trajectory"
#: Which model each evaluation folder planned with, where its folder name does not say.
_MODEL_NOTES = {
    "eval_h100_s10_v2_20261221": " (trained on the 105,912-trajectory pool; the shipped default since session 7)",
    "eval_h100_s7_pool_20261214": " (trained on the 105,912-trajectory pool; the shipped default since session 7)",
    "eval_h200_s5_20261213": " (trained on 12,367 trajectories; the shipped default of sessions 3-6)",
    "eval_h200_s4_20261213": " (trained on 12,367 trajectories; the shipped default of sessions 3-6)",
}

#: Runs whose scored problems are not a fair sample of their set, and why (found after the fact).
_BIAS_NOTES = {
    "eval_h200_s4_20261213": (
        ". **Biased sample:** both sets list their scene families in order and end with dresser, so the runs that "
        "stopped early (global at 85 of 100, hybrid at 97 of 100) left out their last problems, all dresser: global "
        "scored 18 of its 33 dresser problems, hybrid 2 of 5. Session 5's interleaved run (above) scores the set's mix"),
}


#: Runs whose plan times are not latency figures, and why (read from the folder's PROVENANCE.md).
_TIMING_NOTES = {
    "eval_h100_s10_v2_20261221": (
        ". **The plan column mixes two host loads:** session 10's plans ran beside the expert data generator (12 "
        "workers on the other 12 cores; median 0.90 s a plan), session 11's with it off (median 0.565 s); the "
        "latency rows under Speed separate them (`benchmarks/eval_latency.py`)"),
    "eval_h200_s20_v2_20261223": (
        ". **The plan column is a share, not a latency:** three evaluation processes shared the card (WORKERS=3), "
        "so a plan's time is about three times its share of the GPU; the chain by obstacle bucket is in "
        "`eval_h200_s20_v2_20261223/chain_by_bucket.json` and the lone-chain latency under Speed"),
    "eval_h100_s19_v2_20261222": (
        ". **The plan column is a share, not a latency:** three evaluation processes shared the card (WORKERS=3), "
        "every scene padded to 48 obstacle slots"),
}


def eval_blocks() -> list[tuple[list[str], str]]:
    """(whole tables, one-row summary) of each evaluation folder, the headline folders first (newest first)."""
    blocks = []
    def newest(folder):  # the date of its first summary (folder names do not sort by date)
        for f in sorted(folder.rglob("summary.json")):
            return str(_load(f).get("date", ""))
        return ""

    def scored(folder):  # the largest n of its headline sets
        return max((int(_load(f).get("overall", {}).get("n", 0)) for f in eval_run(folder)[0].rglob("summary.json")),
                   default=0)

    folders = sorted(RES.glob("eval_*"), key=lambda f: (newest(f), f.name), reverse=True)  # newest first
    n_max = {f: scored(f) for f in folders}
    # a folder with fewer than SMALL_N problems in every set comes after the others: a first look, not a headline
    for folder in [f for f in folders if n_max[f] >= SMALL_N] + [f for f in folders if n_max[f] < SMALL_N]:
        # the one-variant layout (<set>/summary.json) or eval_sets.py's (<variant>/<set>/...): the default's rows
        run, what = eval_run(folder)
        sets = [s for s in ("global", "both", "hybrid") if (run / s / "summary.json").is_file()]
        if not sets:
            continue
        summ = {s: _load(run / s / "summary.json") for s in sets}
        first = summ[sets[0]]
        meta = first["meta"]
        # one row: where it is, what planned it, n and success a set
        name = f"{folder.name}/{run.name}" if run != folder else folder.name
        cells = "; ".join(f"{s} {summ[s]['overall']['n']:,}: {summ[s]['overall']['success_paper_pct']:.1f}%"
                          for s in sets)
        row = (f"| `{name}` | {first['card']} | {str(first['date'])[:10]} | {_set_version(meta)} | {meta.get('k')} | "
               f"{what} | {cells} |")
        out = []
        if meta.get("interleave"):
            totals = ", ".join(f"{s} {summ[s].get('problems_total', '?'):,}" for s in sets)
            order = (f"each whole set ({totals} problems) planned in interleaved (bit-reversed) order in chunks of "
                     f"{first.get('chunk')} until the call's time limit, so the n scored are an evenly spread sample "
                     "of the set (its scene mix kept)")
        elif meta.get("select") == "spread":
            order = ("n problems evenly spaced over each set (its scene mix kept), evaluated in that order in chunks "
                     f"of {first.get('chunk')} until the call's time limit")
        else:
            order = "the first problems of each set by index"
        order += _BIAS_NOTES.get(folder.name, "") + _TIMING_NOTES.get(folder.name, "")
        if n_max[folder] < SMALL_N:
            order += (f". **Small sample:** at most {n_max[folder]} problems a set, too few to compare with any other "
                      "row; the run is resumable and continues in later device calls")
        commit = f"commit {first['commit']}"
        if (folder / "PROVENANCE.md").is_file():  # planned over several calls and commits, or which model
            commit += f" (`{folder.name}/PROVENANCE.md` says which commit and model planned which chunks)"
        model = pathlib.Path(str(meta.get("model_dir", ""))).name
        out += [f"### Success on our test sets ({folder.name}/{run.name})" if run != folder
                else f"### Success on our test sets ({folder.name})", "",
                f"Card {first['card']}, {first['date']}, {commit}; K = {meta.get('k')}, T = 256, "
                f"{what}; model `{model}`"
                f"{_MODEL_NOTES.get(folder.name, '')}; cost kernel "
                f"{meta.get('cost_kernel', 'xla')}. Problems: {_set_label(meta)}, "
                + order + ".", "",
                "| set | n | success, paper's criterion % | success, M-pi-nets' criterion % | env coll. % | self coll. % "
                f"| start step mean | plan s / problem (chunks of {first.get('chunk')}) | paper's reported success % (their M-pi-nets test set) |",
                "|---|---|---|---|---|---|---|---|---|"]
        for s in sets:
            o = summ[s]["overall"]
            out.append(f"| {s} | {o['n']} | {o['success_paper_pct']:.1f} | {o['success_mpinets_pct']:.1f} | "
                       f"{o['env_collision_pct']:.1f} | {o['self_collision_pct']:.1f} | {o['start_step']['mean']:.1f} | "
                       f"{o['plan_time_s']['mean']:.3f} | {PAPER[s]} |")
        out += ["", "By scene type:", "",
                "| set | scene type | n | success paper % | success M-pi-nets % |", "|---|---|---|---|---|"]
        for s in sets:
            for scene, o in sorted(summ[s]["by_scene_type"].items()):
                out.append(f"| {s} | {scene} | {o['n']} | {o['success_paper_pct']:.1f} | {o['success_mpinets_pct']:.1f} |")
        out.append("")
        fig = folder / "figure1_start_steps.png"
        if fig.is_file():
            out += ["Chosen guidance start steps per scene type (the paper's Figure 1, with our data; "
                    "`experiments/figure1_start_steps.py`):", "", f"![start steps]({fig.relative_to(ROOT)})", ""]
        blocks.append((out, row))
    return blocks


def eval_section(full: int | None = None, blocks: list | None = None) -> list[str]:
    """Each evaluation folder's success tables (`eval_blocks`, read here unless given), the headline folders first.
    full: how many folders get their whole tables (None: all, summary.md's); the rest one row each in a table of
    earlier evaluations (the README's, whose full tables stay in experiments/results/summary.md)."""
    blocks = eval_blocks() if blocks is None else blocks
    n = len(blocks) if full is None else full
    out = [line for lines, _ in blocks[:n] for line in lines]
    earlier = [row for _, row in blocks[n:]]
    if earlier:
        out += ["### Earlier evaluations", "",
                ("Older runs of the planner as it then was (other settings, models, test-set versions or fewer "
                 "problems), newest first: n problems and the paper's criterion a set. Their whole tables, by scene "
                 "type too: `experiments/results/summary.md`."), "",
                "| folder | card | date | test sets | K | planner | n and success, paper's criterion |",
                "|---|---|---|---|---|---|---|",
                *earlier, ""]
    return out


def glance_section() -> list[str]:
    """The default planner's success in a few lines for the top of the README: the newest evaluation folder
    holding the default's variant folder (EVAL_VARIANTS[0]), beside the paper's reported numbers."""
    name = EVAL_VARIANTS[0][0]
    folders = [f for f in RES.glob("eval_*") if (f / name).is_dir()]
    dated = []
    for f in folders:
        summ = {s: _load(f / name / s / "summary.json") for s in ("hybrid", "global", "both")
                if (f / name / s / "summary.json").is_file()}
        if summ:
            dated.append((max(str(v.get("date", "")) for v in summ.values()), f, summ))
    if not dated:
        return []
    _, folder, summ = max(dated, key=lambda x: (x[0], x[1].name))
    rows = [f"| {s} | {v['problems_done']:,} of {v.get('problems_total', 0):,} | {v['overall']['success_paper_pct']:.1f}% | "
            f"{v['overall']['success_mpinets_pct']:.1f}% | {PAPER[s]} |" for s, v in summ.items()]
    cards = ", ".join(sorted({str(v.get("card")) for v in summ.values()}))
    return [("**At a glance** (the default planner, K = 500, on our regenerated v2 sets; the last column is the "
             "paper's, on M-pi-nets' own sets, so not the same problems):"), "",
            "| set | problems planned | success, paper's criterion | M-pi-nets' criterion | the paper's reported % |",
            "|---|---|---|---|---|", *rows, "",
            f"From `{folder.relative_to(ROOT)}/{name}` ({cards}); every table and figure is under Results below."]


def _replace_block(body: str, start: str, end: str, text: str, placeholder: str) -> str:
    block = f"{start}\n{text}{end}"
    if start in body:
        head, rest = body.split(start, 1)
        return head + block + rest.split(end, 1)[1]
    return body.replace(placeholder, block)


def paired_section() -> list[str]:
    """Two planners on the same problems (experiments/paired_compare.py): the overall rows of each comparison."""
    out = []
    for folder in sorted(RES.glob("paired_*")):
        d = _load(folder / "paired.json")
        a, b = d["a_label"], d["b_label"]
        out += [f"### {a} against {b} on the same problems (`{folder.relative_to(ROOT)}/paired.md`, by scene type there)", "",
                f"From `{d['a']}` ({a}) and `{d['b']}` ({b}), matched by problem digest; p: exact two-sided McNemar "
                "test on the problems only one of them solved.", "",
                f"| set | criterion | paired n | {a} % | {b} % | only {a} | only {b} | p |", "|---|---|---|---|---|---|---|---|"]
        for name, r in d["sets"].items():
            for key in ("success_paper", "success_mpinets"):
                c = r[key]
                out.append(f"| {name} | {key.removeprefix('success_')} | {c['n']} | {c['a_pct']:.1f} | {c['b_pct']:.1f} | "
                           f"{c['only_a']} | {c['only_b']} | {c['mcnemar_p']:.3g} |")
        out.append("")
    return out


def testset_section() -> list[str]:
    out = []
    for version in ("v2", "v1", "pilot"):
        card = ROOT / "data" / "testsets" / version / "testsets.json"
        if not card.is_file():
            continue
        d = _load(card)
        out += [f"### The {version} test sets (`data/testsets/{version}/`)", "",
                "| set | problems | tabletop | cubby | merged cubby | dresser |", "|---|---|---|---|---|---|"]
        for s in ("global", "both", "hybrid"):
            ps = d[s]["per_scene"]
            cells = " | ".join(f"{ps[f]['kept']} of {ps[f]['wanted']}" for f in ("tabletop", "cubby", "merged_cubby", "dresser"))
            out.append(f"| {s} | {d[s]['size']} | {cells} |")
        out.append("")
        if (ROOT / "docs" / "data" / f"testsets_{version}_card.md").is_file():
            out += [f"Data card with solve rates and throughput: `docs/data/testsets_{version}_card.md`.", ""]
    return out


def training_section() -> list[str]:
    out = ["### Training", "", "| run | data (trajectories) | optimiser | compute | steps | final loss | samples/s | compile s | wall s | card |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for run in sorted((RES / "training").glob("*/summary.json")):
        s, c = _load(run), _load(run.parent / "config.json")
        tr = c.get("train", {})
        n = run.parent.name.rsplit("_", 1)[-1]
        card = str(s.get("card", "gpu: NVIDIA H100 80GB HBM3")).replace("gpu: ", "")
        out.append(f"| {run.parent.name} | {n} | {tr.get('optimizer')} lr {tr.get('lr')} | {c['model']['dtype']} | "
                   f"{s['steps']} of {tr.get('steps')} | {s['final_loss']:.4f} | {s['samples_per_s']:,.0f} | "
                   f"{s['compile_s']:.0f} | {s['wall_s']:.0f} | {card} |")
    out += ["", "![loss](experiments/results/training/loss.png)", ""]
    return out


def speed_section() -> list[str]:
    out = ["### Speed (each row one run on the card named)", "", "| what | value | card | file |", "|---|---|---|---|"]
    for name in ("bench_train_gpu_h100_fp32.json", "bench_train_gpu_h100_bf16.json"):
        p = BENCH / name
        if p.is_file():
            d = _load(p)
            out.append(f"| unguided chain K=500, T=256, {d['dtype']} | {d['reverse_chain']['chain_s_median']:.3f} s | {d['machine']} | `{name}` |")
            ts = d["train_step"]
            out.append(f"| training step, batch {ts['batch']}, {d['dtype']} | {ts['step_s_median'] * 1e3:.1f} ms "
                       f"({ts['samples_per_s']:,.0f} samples/s; 2,500 steps = {2500 * ts['step_s_median']:.0f} s + compile) "
                       f"| {d['machine']} | `{name}` |")
    p = BENCH / "costs_gpu_h100.json"
    if p.is_file():
        d = _load(p)
        r = d["results"]
        out.append(f"| sum of costs K=500, H=50, 40 boxes: value / value + gradient | {r['value_paper']['median_s'] * 1e3:.2f} / "
                   f"{r['value_and_grad_paper']['median_s'] * 1e3:.2f} ms | {d['machine']} | `costs_gpu_h100.json` |")
    for p in sorted(BENCH.glob("plan_*_2026*.json")):
        d = _load(p)
        for lat in d.get("latency", []):
            b = lat["bucket"]
            what = "80 padded obstacle slots" if b == 0 else f"real obstacles packed in buckets of {b}"
            if "kernel" in d:
                what += f", cost kernel {d['kernel']}"
            if lat.get("time_table") is False:
                what += ", time path inside the loop"
            if lat.get("steps_per_iteration", 1) != 1:
                what += f", {lat['steps_per_iteration']} steps per loop iteration"
            if "command_buffer" in d.get("xla_flags", ""):
                what += ", XLA command buffers (" + d["xla_flags"].split("=", 1)[1].split()[0] + ")"
            det = {True: "; warm reruns bit-identical", False: "; warm reruns DIFFER"}.get(lat.get("deterministic"), "")
            steps = lat.get("chain_steps", 256)  # bench_plan --sample-steps (session 30): a respaced chain
            chain = "T=256" if steps == 256 else f"{steps} of T=256 steps (respaced, detector scaled)"
            parts = f"chain {lat['median_chain_s']:.3f} s"
            if lat.get("ik_device", "default") != "default":
                what += f", IK on the {lat['ik_device']} device"
            if "chain_steps" in lat:  # session 30 on: the other parts too
                parts += f", IK {lat['median_ik_s']:.3f} s, check {lat['median_check_s']:.3f} s"
            out.append(f"| one plan, K={d['k']}, {chain}, shipped model (IK + chain + check), {what}, warm | median "
                       f"{lat['median_total_s']:.3f} s ({parts}) over {len(lat['rows'])} problems "
                       f"x {len(lat['rows'][0]['warm'])}{det} | {d['card']} | `{p.name}` |")
        for th in d.get("throughput", []):  # bench_plan.py --sections throughput: P problems per chain
            loop = ""
            if th["P"] > 1 and "lockstep" in th:  # session 26 on: which batch chain
                loop = ", lockstep scan" if th["lockstep"] else ", vmapped while loops"
            kern = f", kernel {th['kernel']} (slices of {th['kernel_slice']})" if th.get("kernel_slice") else ""
            cold = ("cold pass" if th.get("cold_pass", True) else "one chunk a bucket first")
            if th.get("sample_steps"):
                loop += f", {th['sample_steps']} of 256 steps (respaced)"
            if th.get("ik_device", "default") != "default":
                loop += f", IK on the {th['ik_device']} device"
            if th.get("check_workers"):
                loop += f", checks in {th['check_workers']} worker processes"
            out.append(f"| throughput, K={th['k']}, {th['P']} problems per chain{loop}, bucket {th['bucket']}{kern}, "
                       f"{th['problems']} problems of {_set_name(str(d.get('set', '?')))}, warm pass | "
                       f"{th['problems_per_s']:.2f} problems/s ({th['warm_pass_s']:.1f} s; {cold} "
                       f"{th['cold_pass_s']:.0f} s with {th['compiles']} compiles) | {d['card']} | `{p.name}` |")
        if "floor" in d:
            f = d["floor"]
            out.append(f"| one plan, K={d['k']}, guidance off (the method's floor), warm | median {f['median_total_s']:.3f} s "
                       f"(chain {f['median_chain_s']:.3f} s) | {d['card']} | `{p.name}` |")
    for p in sorted(BENCH.glob("parts_*_2026*.json")):  # benchmarks/bench_chain_parts.py: one chain step's pieces
        d = _load(p)
        flags = " with XLA command buffers" if "command_buffer" in d.get("xla_flags", "") else ""
        if "unet" in d:
            u = d["unet"]
            n = u["unet_kernels"]["fusion"] + u["unet_kernels"]["custom_call"]
            out.append(f"| one U-Net forward per chain step, K={d['k']}{flags}: static loop / traced while loop / bf16 / "
                       f"called per step | {u['unet_fori'] * 1e3:.2f} / {u['unet_while'] * 1e3:.2f} / "
                       f"{u['unet_fori_bf16'] * 1e3:.2f} / {u['unet_call'] * 1e3:.2f} ms ({n} kernels) | {d['card']} | "
                       f"`{p.name}` |")
        if "costs" in d:
            c = d["costs"]
            kern = [k[len("cost_vg_"):] for k in c if k.startswith("cost_vg_") and "kernels" not in k]
            vals = " / ".join(f"{c['cost_value_' + k] * 1e3:.2f} / {c['cost_vg_' + k] * 1e3:.2f}" for k in kern)
            out.append(f"| costs per chain step, K={d['k']}, bucket {c['obstacle_slots']}{flags}, FK products as "
                       f"{ {'small': 'multiply-adds', 'dot': 'dots'}.get(d.get('mm'), 'dots') }: value / value + gradient ({', '.join(kern)}) | {vals} ms | {d['card']} | "
                       f"`{p.name}` |")
    for p in sorted(BENCH.glob("latency_*_2026*.json")):  # benchmarks/eval_latency.py: an evaluation's own plan timings
        d = _load(p)
        a = d.get("all", {})
        if "parts_s" not in a:
            continue
        cards = sorted({str(v.get("card")) for v in d["sets"].values()})
        pt, fam = a["parts_s"], a.get("total_s_by_scene", {})
        fams = ", ".join(f"{f} {v['median']:.2f}" for f, v in sorted(fam.items()))
        out.append(f"| one plan at P = 1 in an evaluation, K=500, T=256, {d['label']}: median total (IK / chain / check) "
                   f"| {pt['total']['median']:.3f} s ({pt['ik']['median']:.3f} / {pt['chain']['median']:.3f} / "
                   f"{pt['check']['median']:.3f} s) over {pt['total']['n']} plans, p90 {pt['total']['p90']:.2f} s; by family "
                   f"{fams} s | {', '.join(cards)} | `{p.name}` |")
    for p in sorted(BENCH.glob("bench_check_mjx_*_2026*.json")):  # benchmarks/bench_check.py --mjx-only
        d = _load(p)
        m = d.get("mjx", {})
        tags = [k[: -len("_run_s")] for k in m if k.endswith("_run_s")]
        for t in tags:
            out.append(f"| MJX mesh check, {m['K']} x {m['H']} configurations, {m['cuboids']} cuboids, hulls:self pairs "
                       f"`{t}`: run / compile | {m[t + '_run_s']:.3f} s / {m[t + '_compile_s']:.0f} s (agreement with "
                       f"MuJoCo CPU: env {m[t + '_env_agreement_with_mujoco_cpu']:.4f}, self "
                       f"{m[t + '_self_agreement_with_mujoco_cpu']:.4f}) | {d['machine'].replace('gpu: ', '')} | `{p.name}` |")
        for k, v in m.items():
            if k.endswith("_error"):
                out.append(f"| MJX mesh check, {m['K']} x {m['H']}, `{k[:-len('_error')]}` | failed: {v[:120]} | "
                           f"{d['machine'].replace('gpu: ', '')} | `{p.name}` |")
    for p in sorted(BENCH.glob("throughput_*_2026*.json")):  # benchmarks/eval_throughput.py: n processes on one GPU
        d = _load(p)
        for folder, f in d.get("folders", {}).items():
            g = f.get("by_workers", {})
            cards = sorted({str(c.get("card")) for c in f.get("calls", [])})
            for n, r in sorted(g.items(), key=lambda kv: int(kv[0])):
                if n == "1" or "steady_ratio_to_1" not in r:
                    continue
                one = g["1"]
                out.append(f"| evaluation throughput, {n} processes sharing the GPU against 1, K={f['meta'].get('k')}, "
                           f"`{f['meta'].get('variant')}` on {f['meta'].get('set')}, bucket {f['meta'].get('obstacle_bucket')}: "
                           f"problems/s (mean plan s, chain s) | {r['steady_problems_per_s']:.2f} against "
                           f"{one['steady_problems_per_s']:.2f} ({r['steady_ratio_to_1']:.2f}x; {r['mean_s']['total']:.3f} s, "
                           f"{r['mean_s']['chain']:.3f} s against {one['mean_s']['total']:.3f} s, {one['mean_s']['chain']:.3f} s) "
                           f"over {r['records']} and {one['records']} plans | {', '.join(cards)} | `{p.name}` |")
    for p in sorted(BENCH.glob("bucket_agreement_*_2026*.json")):  # benchmarks/bucket_agreement.py: plans at two buckets
        d = _load(p)
        b = [str(x) for x in d["buckets"]]
        ch = d["median_chain_s"]
        out.append(f"| one plan at obstacle buckets {' / '.join(b)}, K={d['k']}, w = {d['w']}, kernel {d['kernel']} "
                   f"(slices of {d['kernel_slice'] or 'one block'}), the same {d['n']} problems: median chain | "
                   f"{' / '.join(f'{ch[x]:.3f}' for x in b)} s ({d['chain_ratio_to_reference'][b[-1]]:.2f}x); candidates "
                   f"{'bit-identical' if d['identical'] else 'differ'}, verdicts agree on {d['verdicts_agree']} of {d['n']} "
                   f"| {d['card']} | `{p.name}` |")
    p = BENCH / "plan_smoke_h100_first_model.json"
    if p.is_file():
        d = _load(p)
        warm = sorted(r["timings"]["total"] for r in d["rows"])
        out.append(f"| one plan, K=500, T=256, fp32 pilot model (IK + chain + check), warm | median "
                   f"{warm[len(warm) // 2]:.2f} s over {len(warm)} problems | {d['machine']} | `plan_smoke_h100_first_model.json` |")
    p = BENCH / "costs_cpu.json"
    if p.is_file():
        d = _load(p)
        r = d["results"]
        out.append(f"| sum of costs K=500: value / value + gradient | {r['value_paper']['median_s']:.2f} / "
                   f"{r['value_and_grad_paper']['median_s']:.2f} s (load {d.get('load_average_1min', 0):.0f}) | {d['machine']} | `costs_cpu.json` |")
    return out + [""]


def kernel_section() -> list[str]:
    """The fused Pallas cost kernel against XLA's path, from bench_costs runs with several kernels."""
    out = []
    for p in sorted(BENCH.glob("costs_gpu_*.json")):
        d = _load(p)
        kernels = d.get("shape", {}).get("kernels", [])
        if "pallas" not in kernels or "xla" not in kernels:
            continue
        r, checks = d["results"], d.get("checks", {})
        Ks, Bs = d["shape"]["K"], d["shape"]["B"]
        Ks, Bs = (Ks if isinstance(Ks, list) else [Ks]), (Bs if isinstance(Bs, list) else [Bs])
        out += [f"### The fused cost kernel (`socdiff_jax/costs_kernel.py`) against XLA's path ({p.name})", "",
                f"Card {d['machine']}, {d['date']}, commit {d['commit']}; H = {d['shape']['H']}, twelve guides, "
                "value = J of every sample, value + gradient = J and dJ/dtraj (FK and its transpose included).", "",
                "| samples | obstacle slots | XLA value ms | kernel value ms | XLA value + grad ms | kernel value + grad ms "
                "| speed-up (value + grad) | max rel. J diff | max grad diff / max grad | bit-identical rerun (XLA, kernel) |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for K in Ks:
            for B in Bs:
                cell = lambda n, k: r.get(f"{n}/{k}/K{K}/B{B}", {}).get("median_s")
                xv, kv = cell("value_paper", "xla"), cell("value_paper", "pallas")
                xg, kg = cell("value_and_grad_paper", "xla"), cell("value_and_grad_paper", "pallas")
                if None in (xv, kv, xg, kg):
                    continue
                ck, cx = checks.get(f"pallas/K{K}/B{B}", {}), checks.get(f"xla/K{K}/B{B}", {})
                out.append(f"| {K:,} | {B} | {xv * 1e3:.2f} | {kv * 1e3:.2f} | {xg * 1e3:.2f} | {kg * 1e3:.2f} | "
                           f"{xg / kg:.1f}x | {ck.get('max_rel_value_diff', float('nan')):.1e} | "
                           f"{ck.get('max_grad_diff_over_max_grad', float('nan')):.1e} | "
                           f"{cx.get('bit_identical_rerun')}, {ck.get('bit_identical_rerun')} |")
        out.append("")
    return out


def tables_section() -> list[str]:
    """Table 1 of experiments/results/tables/tables.md (written by experiments/paper_tables.py)."""
    p = RES / "tables" / "tables.md"
    found = _table_under(p, "## Table 1") if p.is_file() else None
    if found is None:
        return []
    heading, rows = found
    return (["#" + heading + " (`experiments/paper_tables.py`; Tables 2 and 3 and every source: "
             "`experiments/results/tables/tables.md`)", ""] + rows
            + ["Our cells use subsets (n per cell) of our regenerated sets, not the paper's problems; CHOMP and "
               "the OMPL planners ran on one CPU core.", ""]
            + ([f"The same tables on the v2 sets (1,800 problems each in M-pi-nets' mix): "
                f"`{(RES / 'tables_v2' / 'tables.md').relative_to(ROOT)}`. Its Table 1 (a variant's cell adds its "
                "pairing on the same problems with the run its cell names: `dynamic`, or the default planner):", ""]
               + (_table_under(RES / "tables_v2" / "tables.md", "## Table 1") or ("", []))[1]
               + table1_figure_lines()
               + ["Its Table 2 (fixed guidance start steps against dynamic, v2 Both, each variant paired with "
                  "dynamic on the same problems):", ""]
               + (_table_under(RES / "tables_v2" / "tables.md", "## Table 2") or ("", []))[1]
               + ["Its Table 3 (the costs' gradient on x_t against x̂0, v2 Both, each variant paired with dynamic "
                  "on the same problems):", ""]
               + (_table_under(RES / "tables_v2" / "tables.md", "## Table 3") or ("", []))[1]
               if (RES / "tables_v2" / "tables.md").is_file() else [])
            + cpu_tables_section())


def table1_figure_lines() -> list[str]:
    """The v2 Table 1 as a figure (experiments/table1_figure.py's experiments/results/table1_v2/), where drawn."""
    png = RES / "table1_v2" / "table1.png"
    if not png.is_file():
        return []
    return [(f"The same Table 1's rows of ours as a figure (`experiments/table1_figure.py`, Wilson 95% intervals; "
             f"open markers: incomplete runs; `{(RES / 'table1_v2' / 'table1.md').relative_to(ROOT)}`):"), "",
            f"![Table 1, our success per v2 test set]({png.relative_to(ROOT)})", ""]


def cpu_tables_section() -> list[str]:
    """Table 1 at CPU scale (K = 32, experiments/results/tables_cpu_k32/tables.md): the rows with a result only."""
    p = RES / "tables_cpu_k32" / "tables.md"
    found = _table_under(p, "## Table 1") if p.is_file() else None
    if found is None:
        return []
    head, *rows = [r for r in found[1] if r]
    ran = [r for r in rows[1:] if any(c.strip() != "not run" for c in r.strip("|").split("|")[2:5])]
    intro = (f"At CPU scale (K = 32, a 2-core AMD EPYC, sessions 12-17, while the device had no time; with the w = 0.1 "
             f"/ 12 probes): `{p.relative_to(ROOT)}`, Table 1's rows that ran (v2 Both, a variant's cell adds its "
             "pairing with `dynamic` on the same problems; each folder's PROVENANCE.md has the rest of its pairings):")
    return [intro, "", head, rows[0], *ran, ""]


def _figure_section(d: pathlib.Path, stem: str, title: str, alt: str) -> list[str]:
    """A figure script's output folder d (stem.json, stem.md, stem.png) as a section: `title` (formatted with the
    JSON's set and commit), the figure, then the script's own tables with their headings one level down."""
    if not ((d / f"{stem}.md").is_file() and (d / f"{stem}.png").is_file()):
        return []
    r = _load(d / f"{stem}.json")
    body = ["#" + line if line.startswith("## ") else line for line in (d / f"{stem}.md").read_text().splitlines()[1:]]
    return [title.format(set=r["set"], commit=r.get("commit", "unknown")), "",
            f"![{alt}]({(d / f'{stem}.png').relative_to(ROOT)})", *body, ""]


def w_sweep_section() -> list[str]:
    """Success against the guidance scale w (experiments/w_sweep_figure.py), with its tables."""
    return _figure_section(RES / "w_sweep", "w_sweep", "### Success against the guidance scale w ({set}; "
                           "`experiments/w_sweep_figure.py`, commit {commit})", "w sweep")


def scene_w_section() -> list[str]:
    """Success by scene type against the guidance per noise level (experiments/scene_w_figure.py, session 35)."""
    out = []
    for d in (RES / "scene_w", RES / "scene_w_global", RES / "scene_w_hybrid"):  # Both, then Global and Hybrid
        out += _figure_section(d, "scene_w", "### Where each scene type wants its guidance ({set}; "
                               f"`{d.relative_to(ROOT)}/COMMAND.sh`, commit {{commit}})", "scene w")
    return out


def retry_section() -> list[str]:
    """A second try where the first attempt failed (experiments/retry_success.py, session 39): each retry_* folder's
    figure and its all-problems table (the per-scene tables stay in its retry.md)."""
    out = []
    for d in sorted(RES.glob("retry_*"), reverse=True):  # retry_h100_... (planned) before retry_from_records_...
        if not ((d / "retry.json").is_file() and (d / "retry.png").is_file()):
            continue
        r = _load(d / "retry.json")
        under = _table_under(d / "retry.md", "## All problems")
        table = under[1] if under else [""]
        how = "`COMMAND.sh`" if (d / "COMMAND.sh").is_file() else "`experiments/retry_success.py`"
        out += [(f"### A second try where the planner failed (`{d.relative_to(ROOT)}`, {how}, commit "
                 f"{r.get('commit', 'unknown')})"), "",
                (f"First attempt: `{r['ref']}`. Where its final check passed no candidate, the retry's record of that "
                 "problem counts instead (`PlannerConfig.retry_w`, `retry_steps`: ours, not the paper's); per scene "
                 f"type and paired between retries in `{(d / 'retry.md').relative_to(ROOT)}`."), "",
                f"![retry]({(d / 'retry.png').relative_to(ROOT)})", "", *table]
    return out


def wsplit_section() -> list[str]:
    """Half the candidates at another guidance scale in one chain (experiments/split_halves.py, session 40): each
    wsplit_* folder's figure per set, the table on the problems every run scored and which half solved."""
    out = []
    for d in sorted(RES.glob("wsplit_*")):
        for h in sorted(d.glob("halves_*")):
            if not ((h / "halves.json").is_file() and (h / "halves.png").is_file()):
                continue
            r = _load(h / "halves.json")
            common = _table_under(h / "halves.md", "## On the problems every run scored")
            how = "`COMMAND.sh`" if (d / "COMMAND.sh").is_file() else "`experiments/split_halves.py`"
            out += [(f"### Half the candidates at another guidance scale, in one chain ({h.name.removeprefix('halves_')}; "
                     f"`{d.relative_to(ROOT)}`, {how}, commit {r.get('commit', 'unknown')})"), "",
                    (f"`{r['folder']}`: one chain guides candidates k < K / 2 at w and the rest at R w "
                     "(`GuidanceConfig.w_split`, the variant's `+wsplit:R`: ours, not the paper's); the final check returns the lowest-cost "
                     "candidate that passes, from either half. Paired tables (McNemar) and which half solved each "
                     f"problem in `{(h / 'halves.md').relative_to(ROOT)}`; provenance in "
                     f"`{(d / 'PROVENANCE.md').relative_to(ROOT)}`."), "",
                    f"![split halves]({(h / 'halves.png').relative_to(ROOT)})", "",
                    *(common[1] if common else [""])]
    return out


def start_step_section() -> list[str]:
    """Table 2 as a figure: success against the guidance start step (experiments/start_step_figure.py), with its
    tables (each reading's paired rows, the paper's numbers apart)."""
    out = []
    # Both (the paper's set), then Global and Hybrid as far as planned
    for d in (RES / "start_step", RES / "start_step_global", RES / "start_step_hybrid"):
        out += _figure_section(d, "start_step", "### Table 2 as a figure: success against the guidance start step "
                               f"({{set}}; `{d.relative_to(ROOT)}/COMMAND.sh`, commit {{commit}})", "start step")
    return out


def _table_under(path: pathlib.Path, heading: str) -> tuple[str, list[str]] | None:
    """(the heading line, the Markdown table under it and a blank line) of a tables.md file; None without it."""
    lines = path.read_text().splitlines()
    i = next((k for k, line in enumerate(lines) if line.startswith(heading)), None)
    if i is None:
        return None
    rows = []
    for line in lines[i + 1:]:
        if line.startswith("|"):
            rows.append(line)
        elif rows:
            break
    return lines[i], rows + [""]


def figure1_section() -> list[str]:
    """The paper's Figure 1 for one variant over several sets (experiments/figure1_start_steps.py --json)."""
    out = []
    for d in sorted(RES.glob("figure1_*")):
        if not (d / "figure1.json").is_file() or not (d / "figure1_start_steps.png").is_file():
            continue
        r = _load(d / "figure1.json")
        rows = [f"| {s} | {v['variant']} | {v['all']['n']} | {v['all']['mean']:.1f} | {v['all']['std']:.1f} | "
                f"{v['all']['min']}-{v['all']['max']} | {v['all']['never_started']} | `{v['folder']}` |"
                for s, v in r["sets"].items()]
        out += [f"### Chosen guidance start steps by set (the paper's Figure 1, our data: {d.name})", "",
                f"Card {', '.join(sorted({v['card'] for v in r['sets'].values()}))}; drawn by `{r['command']}`.", "",
                "| set | variant | n | mean start | std | range | never started | records |", "|---|---|---|---|---|---|---|---|",
                *rows, "", "By scene type, all sets pooled (mean, range): " + "; ".join(
                    f"{k} {v['mean']:.1f} ({v['min']}-{v['max']}, n = {v['n']})"
                    for k, v in sorted(r["pooled_by_scene_type"].items()))
                + ". The paper says its start step \"varies significantly across scene types\" (its Figure 1, on Both).",
                "", f"![start steps]({(d / 'figure1_start_steps.png').relative_to(ROOT)})", ""]
        by_start = {s: v["success_by_start_step"] for s, v in r["sets"].items() if v.get("success_by_start_step")}
        if by_start:
            bins = list(next(iter(by_start.values())))
            out += ["Success (paper's criterion) by start step. t = 227 is where the detector's EMA warm-up flattens "
                    "(`GuidanceConfig.min_uniformity_rel`): the start of problems whose cost weights stay one-hot "
                    "until then, not a peak of uniformity. The detector answers the problem, so this says which "
                    "problems start there, not that the start causes the failures.", "",
                    "| set | " + " | ".join(f"start {b}" for b in bins) + " |", "|---|" + "---|" * len(bins),
                    *[f"| {s} | " + " | ".join(f"{v[b]['pct']:.1f}% of {v[b]['n']}" if v[b]["n"] else "-"
                                               for b in bins) + " |" for s, v in by_start.items()], ""]
    return out


def start_overlap_section() -> list[str]:
    """Success by how much the start's link boxes overlap the obstacles' boxes (experiments/start_overlap.py)."""
    md = RES / "start_overlap" / "default_all_starts.md"
    if not md.is_file():
        return []
    body = md.read_text().splitlines()[1:]
    return [f"### Success by the start's box overlap (`{md.parent.relative_to(ROOT)}`, its PROVENANCE.md reads it)",
            *body, ""]


def obb_overlap_section() -> list[str]:
    """The oriented costs against world boxes on the starts that overlap (experiments/obb_overlap_figure.py)."""
    out = []
    for f in sorted(RES.glob("*/obb_overlap.json")):
        where = ("a spread sample of the whole sets, by the start's overlap" if "rest" in _load(f)
                 else "starts inside the world boxes")  # --rest: the problems outside the manifest too
        out += _figure_section(f.parent, "obb_overlap", f"### Obstacles in their own frames on {where} "
                               f"({{set}}; `{f.parent.relative_to(ROOT)}`, commit {{commit}})",
                               "obstacle frames by start overlap")
    return out


def agreement_section() -> list[str]:
    """Two evaluations of the same problems with the same keys, record by record (experiments/record_agreement.py):
    how far the results move with the card, the build or a rewrite meant to compute the same."""
    out = []
    for md in sorted(set(RES.glob("*/agreement.md")) | set(RES.glob("*/*/agreement.md"))):
        lines = md.read_text().splitlines()
        table = [line for line in lines if line.startswith("|")]
        r = _load(md.with_suffix(".json"))
        out += [f"### Record agreement: `{md.parent.relative_to(ROOT)}` (commit {r.get('commit', 'unknown')}; its "
                "PROVENANCE.md, or its parent's, says what was compared)", "",
                f"A = `{r['a']}`, B = `{r['b']}`.", "", *table, ""]
    return out


def literal_rule_section() -> list[str]:
    """M-pi-nets' literal rule (collisions at the waypoints only) from re-planned failures
    (experiments/replan_failures.py compare) and the first segment of the re-plans (experiments/first_segment.py)."""
    out = []
    for f in sorted(RES.glob("*/waypoints_literal/waypoints.json")):
        d = _load(f)
        out += [f"### The criteria at the waypoints only (M-pi-nets' literal rule; `{f.parent.relative_to(ROOT)}`)", "",
                (f"The failures of `{d['orig']}` re-planned with the same keys (`{d['new']}`). A success passes at "
                 "the waypoints as along the segments; a failure adds its waypoint verdict where its re-plan "
                 "reproduced it, else it is unknown (bounds). 'est.' treats the re-plans as second draws: the share "
                 "of those failing along the segments again that pass at the waypoints ('again': passing / failing "
                 "again), applied to every unknown failure."), "",
                *d.get("table", ["(no table: run `experiments/replan_failures.py compare` again)"])]
        png = f.parent.parent / "first_segment" / "first_segment.png"
        if png.is_file():
            out += ["", ("Where the re-plans collide first (`experiments/first_segment.py`): 'first' = in segment 0, "
                         "from the pinned start to waypoint 1; left, segment 0's length against the trajectory's "
                         "median segment; right, the mesh clearance at the start and at waypoint 1."), "",
                    f"![first segment]({png.relative_to(ROOT)})"]
        out.append("")
    return out


def failure_anatomy_section() -> list[str]:
    """Where the failures collide and how success falls with the start's link-box overlap
    (experiments/failure_anatomy.py --json)."""
    out = []
    for d in sorted(RES.glob("failure_anatomy_*")):
        if not (d / "failure_anatomy.json").is_file() or not (d / "failure_anatomy.png").is_file():
            continue
        r = _load(d / "failure_anatomy.json")
        zones = list(next(iter(r["sets"].values()))["failures"])
        rows = [f"| {s} | {sum(v['failures'].values())} | " + " | ".join(str(v["failures"][z]) for z in zones) + " |"
                for s, v in r["sets"].items()]
        e = r["pooled"]["overlap_edges_m3"]
        so = r["pooled"]["success_by_start_overlap"]
        bins = ("clear", "low", "mid", "high")
        line = "; ".join(f"{st} " + ", ".join(f"{so[st][b]['pct']:.1f}% of {so[st][b]['n']}" for b in bins if b in so[st])
                         for st in sorted(so))
        out += [f"### Where the planner fails ({d.name})", "",
                (f"From the records of `{r['folder']}`; the first collision of the returned candidate, the first and "
                 f"last {r['edge']} of {r['waypoints'] - 1} segments counted as start and goal. `{r['command']}`."), "",
                "| set | failures | " + " | ".join(zones) + " |", "|---|---|" + "---|" * len(zones), *rows, "",
                (f"Success by the overlap of the robot's link boxes (the AABBs the costs use) with the obstacles' at "
                 f"the start, bins none / <= {e[0] * 1e6:.0f} / <= {e[1] * 1e6:.0f} / > {e[1] * 1e6:.0f} cm^3 "
                 f"(terciles of the positive overlaps): {line}."), ""]
        sc = r["pooled"].get("success_by_start_clearance")
        if sc:
            cb = list(r["pooled"]["start_failures_by_clearance"])
            cl = "; ".join(f"{g} " + ", ".join(f"{b} {sc[g][b]['pct']:.1f}% of {sc[g][b]['n']}" for b in cb if b in sc[g])
                           for g in sorted(sc, key=lambda g: (g == "all", g)))
            sf = r["pooled"]["start_failures_by_clearance"]
            out += [(f"Success by the mesh clearance at the start (the moving robot's meshes to the nearest obstacle, "
                     f"`MeshChecker.env_clearance`, capped at {r['clearance_cap_m'] * 100:.0f} cm): {cl}. The "
                     f"{sum(sf.values())} failures that collide leaving the start by that clearance: "
                     + ", ".join(f"{b} {v}" for b, v in sf.items()) + "."
                     + ("" if "start_failures_how" not in r["pooled"] else
                        " Of them, {first_segment} first collide in the very first segment (waypoint 0 to 1), {nearest_pair}"
                        " with the pair nearest at the start and {nearest_obstacle} with its nearest obstacle."
                        .format(**r["pooled"]["start_failures_how"]))), ""]
        for s, t in r.get("transitions", {}).items():
            out += [f"Against `{r['against']}` on {s}'s {t['n']} shared problems (its zone -> ours): "
                    + ", ".join(f"{k} {v}" for k, v in t["counts"].items()) + ".", ""]
        out += [f"![failure anatomy]({(d / 'failure_anatomy.png').relative_to(ROOT)})", ""]
    return out


def figure2_section() -> list[str]:
    """The paper's Figure 2 with our data (experiments/figure2_uncertainty.py), newest run first."""
    out = []
    for d in sorted(RES.glob("figure2*"), reverse=True):
        if not (d / "figure2.json").is_file() or not (d / "figure2.png").is_file():
            continue
        r = _load(d / "figure2.json")
        starts = ", ".join(f"{row['scene']} t = {row['start_step']}" for row in r["rows"])
        out += [f"### U_t, its EMA and the guidance start (the paper's Figure 2, our data: {d.name})", "",
                f"Card {r['card']}, {r['date']}, commit {r['commit']}; K = {r['k']} (the paper's K is 500; U_t is a "
                f"softmax statistic over the K samples, so its level depends on K), gamma = {r['gamma']}, "
                f"epsilon = {r['epsilon_rel']} x U~; start steps: {starts}. `experiments/figure2_uncertainty.py`.", "",
                f"![U_t]({(d / 'figure2.png').relative_to(ROOT)})", ""]
    return out


def _set_name(path: str) -> str:
    """data/testsets/v2/both.h5 -> 'v2/both' (the build and the set)."""
    p = pathlib.Path(path)
    return f"{p.parent.name}/{p.stem}"


def peers_section() -> list[str]:
    # ompl_baseline (v1 sets), ompl_baseline_v2, ...; whole-set runs are stored gzipped (ompl_baseline.py --gzip)
    files = sorted([*RES.glob("ompl_baseline*/*.json"), *RES.glob("ompl_baseline*/*.json.gz")])
    if not files:
        return []
    out = ["### Classical peers: OMPL on our problems (one CPU core)", "",
           "`experiments/ompl_baseline.py`: each problem gets the start and the goal pose; the goal goes through "
           "the same IK as our planner (64 seeds, collision-free distinct solutions as OMPL goal states), the path "
           "through our expert's shortcutting and time parameterisation, and the result through the same final "
           "mesh check. Time is the whole pipeline (IK + planning + smoothing) in one single-threaded process on "
           "the CPU machine named. These are n problems spread over each set, not the problems of the GPU "
           "evaluation above (whose time limit cut the global and hybrid runs short), so compare rates with care. "
           "The global set holds only problems our OMPL RRT-Connect expert solved with a 15 s budget, which "
           "favours OMPL there; with 1 s it misses most where it struggled (dresser).", "",
           "| set | planner | budget s | n | success paper % | success M-pi-nets % | time s mean | time s median | machine |",
           "|---|---|---|---|---|---|---|---|---|"]
    for f in files:
        d = _load(f)
        out.append(f"| {_set_name(d['set'])} | {d['planner']} | {d['budget_s']:g} | {d['n']} | "
                   f"{d['success_paper_pct']:.1f} | {d['success_mpinets_pct']:.1f} | {d['time_s_mean']:.3f} | "
                   f"{d['time_s_median']:.3f} | {d['machine']} |")
    out += ["", "By scene type (success paper %):", "", "| set | planner | " + " | ".join(
        ("tabletop", "cubby", "merged_cubby", "dresser")) + " |", "|---|---|---|---|---|---|"]
    for f in files:
        d = _load(f)
        ps = d["per_scene"]
        cells = " | ".join(f"{ps[k]['success_paper_pct']:.0f} ({ps[k]['n']})" if k in ps else "-"
                           for k in ("tabletop", "cubby", "merged_cubby", "dresser"))
        out.append(f"| {_set_name(d['set'])} | {d['planner']} | {cells} |")
    return out + [""]


def normalisation_section() -> list[str]:
    f = RES / "normalisation" / "normalisation.json"
    if not f.is_file():
        return []
    d = _load(f)
    out = ["### Joint space: normalised [-1, 1] against raw radians (`experiments/normalisation.py`)", "",
           f"Same data ({d['trajectories']:,} trajectories), seed, steps ({d['steps']}), batch ({d['batch']}) and a small "
           f"U-Net (dims {tuple(d['dims'])}) on {d['machine']}; then {d['k']} unguided samples (plain DDPM, T = 256, "
           f"endpoints inpainted) on each of {d['problems']} problems spread over the v1 global set, scored by the "
           "final mesh check. A CPU-scale measurement: it says which space learns faster at this budget, not "
           "what the full recipe reaches.", "",
           "| joint space | final loss | samples within limits % | mesh-valid samples % | problems with a valid "
           "sample % | mean sq. 2nd difference / expert's | train s |", "|---|---|---|---|---|---|---|"]
    for name, r in d["runs"].items():
        out.append(f"| {name} | {r['final_loss']:.4f} | {r['within_limits_pct']:.1f} | {r['mesh_valid_pct']:.1f} | "
                   f"{r['problems_with_a_valid_sample_pct']:.1f} | {r['mean_sq_second_difference_over_expert']:.0f} | "
                   f"{r['train_wall_s']:.0f} |")
    return out + [""]


def data_size_section() -> list[str]:
    f = RES / "data_size" / "data_size.json"
    if not f.is_file():
        return []
    d = _load(f)
    runs = sorted(d["runs"].values(), key=lambda r: r["trajectories"])
    out = ["### Success against training-set size (`experiments/data_size_curve.py`)", "",
           f"Nested random subsets of the {d['pool'] + d['heldout']:,} verified trajectories "
           f"({d['heldout']:,} held out for the loss), one model each with the same seed, steps ({d['steps']}), "
           f"batch ({d['batch']}) and small U-Net (dims {tuple(d['dims'])}) on {d['machine']}, {d['date'][:10]}, commit "
           f"{d['commit']}; then {d['k']} unguided samples on each of {d['problems']} problems spread over the v1 "
           "global set, the same keys for every model, scored by the final mesh check. A CPU-scale, equal-budget "
           "measurement: it shows whether data or training budget bounds this small model, not what the full "
           "recipe reaches with more data.", "",
           "| trajectories | passes over the data | train loss | held-out loss | samples within limits % "
           "| mesh-valid samples % | problems with a valid sample % |", "|---|---|---|---|---|---|---|"]
    for r in runs:
        out.append(f"| {r['trajectories']:,} | {r['epochs']:.1f} | {r['final_loss']:.4f} | {r['heldout_loss']:.4f} | "
                   f"{r['within_limits_pct']:.1f} | {r['mesh_valid_pct']:.1f} | {r['problems_with_a_valid_sample_pct']:.1f} |")
    png = RES / "data_size" / "data_size.png"
    if png.is_file():
        out += ["", f"![data size]({png.relative_to(ROOT)})"]
    return out + [""] + data_size_full_section()


def data_size_full_section() -> list[str]:
    """The full-recipe points (experiments/data_size_full.py): one row per paired comparison, paper's criterion."""
    f = RES / "data_size_full" / "data_size_full.json"
    if not f.is_file():
        return []
    d = _load(f)
    out = ["#### At the full recipe, from paired model comparisons (`experiments/data_size_full.py`)", "",
           ("Each row sets two models trained with the full recipe on different amounts of expert data side by side "
            "on the same problems (paper's criterion; M-pi-nets' in `experiments/results/data_size_full/`); "
            "p: exact two-sided McNemar test."), "",
           "| test sets | set | paired n | smaller | % | larger | % | only smaller | only larger | p |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in d["rows"]:
        if r["criterion"] == "success_paper":
            out.append(f"| {r['testsets']} | {r['set']} | {r['n']} | {r['a_trajectories']:,} | {r['a_pct']:.1f} | "
                       f"{r['b_trajectories']:,} | {r['b_pct']:.1f} | {r['only_a']} | {r['only_b']} | {r['mcnemar_p']:.3g} |")
    out += [""] + [f"- {n}" for n in d.get("notes", [])]
    png = f.with_suffix(".png")
    if png.is_file():
        out += ["", f"![data size, full recipe]({png.relative_to(ROOT)})"]
    return out + [""]


#: What the shipped model of session 3 was trained on (its run folder predates data.json).
_DATA_12K = ("12,367 expert trajectories (50 x 7): 3,225 from the first device run (global + hybrid experts, "
             "seed 101, one scene per problem) and 9,142 generated on the CPU (seed 202, 16 problems per scene, "
             "`docs/data/local_cpu_seed202_card.md`)")


def shipped_run() -> pathlib.Path:
    """The training run behind the shipped model: named in default_model/TRAINING_RUN (one line), else
    the first shipped run (shipped_adam_bf16_12k)."""
    pointer = ROOT / "socdiff_jax" / "assets" / "default_model" / "TRAINING_RUN"
    name = pointer.read_text().strip() if pointer.is_file() else "shipped_adam_bf16_12k"
    return RES / "training" / name


def training_card() -> str:
    """The card beside the shipped model: data, recipe, steps, wall time, card, final loss."""
    model_dir = ROOT / "socdiff_jax" / "assets" / "default_model"
    run = shipped_run()
    cfg, summ = _load(model_dir / "config.json"), _load(run / "summary.json")
    tr = _load(run / "config.json").get("train", {})
    data = _load(run / "data.json")["description"] if (run / "data.json").is_file() else _DATA_12K
    m = cfg["model"]
    return "\n".join([
        "# The shipped default model: training card", "",
        f"Generated by `experiments/report.py` from `experiments/results/training/{run.name}/`.", "",
        f"- network: temporal U-Net, dims {m['dims']}, {cfg['meta']['num_params']:,} parameters, compute "
        f"{m['dtype']}, weights stored as {cfg.get('params_dtype')} (`params.npz`, EMA weights: {cfg['meta']['use_ema']})",
        f"- diffusion: T = {cfg['diffusion']['T']}, {cfg['diffusion']['kind']} betas {cfg['diffusion']['beta_start']} .. "
        f"{cfg['diffusion']['beta_end']}, epsilon prediction, joints normalised to [-1, 1]: {cfg['normalised']}",
        f"- data: {data}",
        f"- recipe: {tr.get('optimizer')} lr {tr.get('lr')}, batch {tr.get('batch')}, warm-up {tr.get('warmup')}, "
        f"grad clip {tr.get('grad_clip')}, EMA {tr.get('ema_decay')}; planned {tr.get('steps')} steps, "
        + (f"stopped by the job's time limit after {summ['steps']}" if summ.get("stopped_early") else f"ran {summ['steps']}")
        + f" (meta complete: {cfg['meta'].get('complete')})",
        f"- wall time {summ['wall_s']:.0f} s of which compile {summ['compile_s']:.0f} s; "
        f"{summ['samples_per_s']:,.0f} samples/s; card {summ.get('card', '?').removeprefix('gpu: ')} ({summ.get('date', '?')})",
        f"- loss (epsilon MSE, interior waypoints): first logged {summ['first_loss']:.3f}, final {summ['final_loss']:.4f}",
        "- why Adam and not the paper's SGD: in the same 140 s on the same card, SGD lr 0.008 (momentum 0.9) "
        "reached a loss of 0.208 and Adam lr 1e-3 0.059 (`experiments/results/training/pilot_*`); the SGD "
        "recipe stays available (`socdiff train --optimizer sgd`, the default).", ""])


def main() -> int:
    head = ["## Results", "",
            "Every number below is read from a committed result file by `experiments/report.py`; the paper's "
            "numbers appear only in columns labelled as the paper's. Our test sets are regenerated in "
            "M-pi-nets' style with our own experts, so they are not the paper's problems.", ""]
    rest = paired_section() + tables_section() + start_step_section() + retry_section() + wsplit_section() + w_sweep_section() + scene_w_section() + figure1_section() + failure_anatomy_section() + start_overlap_section() + obb_overlap_section() + agreement_section() + literal_rule_section() + figure2_section() + peers_section() + testset_section() + training_section() + normalisation_section() + data_size_section() + speed_section() + kernel_section()
    blocks = eval_blocks()
    text = "\n".join(head + eval_section(blocks=blocks) + rest).rstrip() + "\n"  # every evaluation's whole tables
    (RES / "summary.md").write_text(text)
    readme = ROOT / "README.md"
    body = readme.read_text()
    short = "\n".join(head + eval_section(full=README_EVALS, blocks=blocks) + rest).rstrip() + "\n"  # the newest in full, a row each after
    body = _replace_block(body, START, END, short, "RESULTS_PLACEHOLDER")
    glance = "\n".join(glance_section()).rstrip()
    body = _replace_block(body, GLANCE_START, GLANCE_END, glance + "\n" if glance else "", "GLANCE_PLACEHOLDER")
    readme.write_text(body)
    (ROOT / "socdiff_jax" / "assets" / "default_model" / "TRAINING.md").write_text(training_card())
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
