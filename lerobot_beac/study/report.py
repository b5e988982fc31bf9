"""`beac-study report <out>`: markdown tables and figures from `<out>/results.jsonl` alone.

Deterministic: the same results file gives byte-identical `report.md` and figures (rows are
ordered by the study file's variants, methods and seeds; the PNGs carry no timestamp).

Statistics, as reported:
* success rate, mean ± std over training seeds, the std over seeds with ddof = 0, which is
  how the paper's table reads (its 88 ± 7.5 is {80, 80, 90, 90, 100} at ddof = 0);
* a 95% confidence interval of the success rate over all evaluation episodes of a method
  pooled (Wilson score interval, `scipy.stats.binomtest`). It covers the sampling of
  episodes, not the spread between training seeds, which the ± std shows;
* mode prediction accuracy and action prediction loss (MSE, env units, x 1e-5 as in the
  paper) on held-out demonstrations, mean ± std over seeds. The action loss is taken on the
  task-oriented frames (c_t = 1) for every method, so that it compares across methods; the
  all-frame figure is given beside it.
"""

from __future__ import annotations

import json
import re
import textwrap
from collections import defaultdict
from pathlib import Path

import numpy as np

from lerobot_beac.study.results import latest_by_run, read_rows
from lerobot_beac.study.spec import DEFAULT_VARIANT

METHOD_NAMES = {
    "ours": "Ours",
    "ours_wo_past": "Ours w/o past",
    "ours_wo_future": "Ours w/o future",
    "ours_wo_reg": "Ours w/o reg",
    "bc_w_switch": "BC w/ switch",
    "bc_w_belief": "BC w/ belief",
    "bc": "BC",
}
LOSS_SCALE = 1e-5  # the paper's unit for the action prediction loss


class ReportError(RuntimeError):
    pass


def method_name(method: str) -> str:
    return METHOD_NAMES.get(method, method)


def mean_std(values) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "--"
    return f"{np.mean(values):.1f} ± {np.std(values):.1f}"


def mean_std_precise(values, scale: float = 1.0, digits: int = 2) -> str:
    values = [v / scale for v in values if v is not None]
    if not values:
        return "--"
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def wilson_interval(successes: int, episodes: int) -> tuple[float, float]:
    from scipy.stats import binomtest

    ci = binomtest(successes, episodes).proportion_ci(confidence_level=0.95, method="wilson")
    return 100.0 * ci.low, 100.0 * ci.high


def load(out: Path) -> tuple[dict, list[dict]]:
    """The study file as run (for order and the paper's numbers) and the current row of each run."""
    results = out / "results.jsonl"
    rows = read_rows(results)
    if not rows:
        raise ReportError(
            f"No finished runs in {results}: run `beac-study run <study file> --out {out}` first."
        )
    study_file = out / "study.json"
    study = json.loads(study_file.read_text()) if study_file.is_file() else {}
    latest = list(latest_by_run(rows).values())
    variants = [v["name"] for v in study.get("variants", [])] or [DEFAULT_VARIANT]
    methods = {m: i for i, m in enumerate(study.get("methods", []))}
    for variant in study.get("variants", []):
        for m in variant.get("methods", []):
            methods.setdefault(m, len(methods))
    wanted = set(variants) if study else None
    latest = [r for r in latest if wanted is None or r["variant"] in wanted]
    order = {v: i for i, v in enumerate(variants)}
    latest.sort(
        key=lambda r: (order.get(r["variant"], 99), methods.get(r["method"], 99), r["method"], r["seed"])
    )
    return study, latest


def grouped(rows: list[dict], *keys) -> dict:
    groups = defaultdict(list)
    for row in rows:
        groups[tuple(row[k] for k in keys)].append(row)
    return groups


# The paper's columns a study file may give per method: (key, header, digits).
PAPER_COLUMNS = [
    ("success", "paper: success %", 0),
    ("mode_accuracy", "paper: mode acc. %", 2),
    ("action_loss", "paper: action loss [1e-5]", 2),
    ("train_seconds", "paper: train s", None),
]


def method_table(rows: list[dict], paper: dict) -> list[str]:
    given = {key for method in dict.fromkeys(r["method"] for r in rows) for key in paper.get(method, {})}
    columns = [c for c in PAPER_COLUMNS if c[0] in given]  # the figures the paper gives for these methods
    header = "| method | seeds | success % (mean ± std) | 95% CI, all episodes | mode acc. % | action loss, task frames [1e-5] | action loss, all frames [1e-5] | train s |"
    header += "".join(f" {title} |" for _, title, _ in columns)
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for (method,), group in grouped(rows, "method").items():
        wins = sum(sum(r["successes"]) for r in group)
        episodes = sum(r["n_episodes"] for r in group)
        low, high = wilson_interval(wins, episodes)
        cells = [
            method_name(method),
            str(len(group)),
            mean_std([r["pc_success"] for r in group]),
            f"{low:.1f} – {high:.1f} ({wins}/{episodes})",
            mean_std_precise([r["mode_accuracy"] for r in group]),
            mean_std_precise([r["action_loss"] for r in group], LOSS_SCALE),
            mean_std_precise([r["action_loss_all"] for r in group], LOSS_SCALE),
            f"{np.mean([r['train_seconds'] for r in group]):.0f}",
        ]
        ref = paper.get(method, {})
        cells += [_paper(ref.get(key), digits) for key, _, digits in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def axis_table(rows: list[dict], study: dict) -> list[str]:
    """Success per method (rows) and axis value (columns), mean ± std over seeds (Table 4's
    layout); the paper's figure in parentheses where the study file gives one."""
    paper = study.get("paper", {})
    variant_of = {r["value"]: r["variant"] for r in rows}
    values = list(dict.fromkeys(r["value"] for r in rows))
    lines = ["| method | " + " | ".join(str(v) for v in values) + " |", "|" + "---|" * (len(values) + 1)]
    for (method,), group in grouped(rows, "method").items():
        by_value = grouped(group, "value")
        cells = [method_name(method)]
        for value in values:
            cell = mean_std([r["pc_success"] for r in by_value.get((value,), [])])
            ref = paper.get(variant_of[value], {}).get(method, {}).get("success")
            cells.append(cell + (f" ({_paper(ref, 0)})" if ref else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _paper(value, digits: int | None) -> str:
    """A paper figure: [mean, std] to ``digits`` decimals, or a single number as it is."""
    if value is None:
        return "--"
    if digits is None:
        return f"{value:g}"
    mean, std = value
    return f"{mean:.{digits}f} ± {std:.{digits if digits else 1}f}"


def write_report(out: Path) -> Path:
    out = Path(out)
    study, rows = load(out)
    name = study.get("name", out.name)
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    lines = [f"# Study `{name}`", ""]
    if study.get("description"):
        lines += [study["description"], ""]
    lines += _provenance(rows, out)

    for (variant,), group in grouped(rows, "variant").items():
        if variant != DEFAULT_VARIANT or len({r["variant"] for r in rows}) > 1:
            lines += [f"## Variant `{variant}`", ""]
        lines += method_table(group, study.get("paper", {}).get(variant, {})) + [""]
        figure = figures / f"success_{_slug(variant)}.png"
        plot_success(group, figure, f"{name}: {variant}")
        lines += [f"![success per method, {variant}](figures/{figure.name})", ""]

    axes = [a for a in dict.fromkeys(r["axis"] for r in rows) if a]
    for axis in axes:
        figure = figures / f"axis_{_slug(axis)}.png"
        plot_axis([r for r in rows if r["axis"] == axis], axis, figure)
        table = axis_table([r for r in rows if r["axis"] == axis], study)
        legend = "; the paper's in parentheses" if any("(" in line for line in table[2:]) else ""
        lines += [f"## Axis `{axis}`", "", f"Success % (mean ± std over seeds{legend}):", "", *table]
        lines += ["", f"![success against {axis}](figures/{figure.name})", ""]

    report = out / "report.md"
    report.write_text("\n".join(lines).rstrip() + "\n")
    return report


def _slug(name) -> str:
    """A file-name-safe form of a variant or axis name ("k=3" -> "k_3")."""
    return re.sub(r"[^A-Za-z0-9.-]+", "_", str(name)).strip("_")


def _provenance(rows: list[dict], out: Path) -> list[str]:
    libraries = sorted(
        {
            ", ".join(f"{n} {v}" for n, v in sorted(r["versions"].items()) if n != "lerobot_policy_beac")
            for r in rows
        }
    )
    commits = sorted(
        {
            r["versions"].get("lerobot_policy_beac", "?")[:7]
            + ("+" if "dirty" in r["versions"].get("lerobot_policy_beac", "") else "")
            for r in rows
        }
    )
    seconds = sum(r["train_seconds"] + r["eval_seconds"] for r in rows)
    first, last = min(r["finished_at"] for r in rows), max(r["finished_at"] for r in rows)
    lines = [
        f"{len(rows)} runs, from `results.jsonl`; lerobot-train + lerobot-eval time "
        f"{seconds / 60:.0f} min in all; runs finished between {first} and {last}.",
        "",
        "Versions: " + "; ".join(libraries) + f"; project commits {', '.join(commits)} "
        "(+: with uncommitted changes; each row's `versions` says which).",
        "",
        "Success: lerobot-eval on held-out env seeds; ± is the std over training seeds (ddof 0, as the "
        "paper); the 95% CI is Wilson's over all episodes pooled. Mode accuracy and action loss: "
        "`beac-offline-metrics` on held-out demonstrations (teacher-forced); the action loss is the "
        "MSE in env units on the task-oriented frames (c_t = 1) for every method; all frames beside it.",
        "",
        "Every row's exact commands are in its `commands` field of results.jsonl.",
        "",
    ]
    return lines


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success(rows: list[dict], path: Path, title: str) -> None:
    plt = _figure()
    groups = grouped(rows, "method")
    names, means, errors = [], [], [[], []]
    for (method,), group in groups.items():
        wins = sum(sum(r["successes"]) for r in group)
        episodes = sum(r["n_episodes"] for r in group)
        low, high = wilson_interval(wins, episodes)
        mean = 100.0 * wins / episodes
        names.append(method_name(method))
        means.append(mean)
        errors[0].append(mean - low)
        errors[1].append(high - mean)
    fig, ax = plt.subplots(figsize=(1.1 * len(names) + 2, 3.2))
    ax.bar(names, means, yerr=errors, capsize=4, color="#4c72b0")
    for (method,), group in groups.items():  # each training seed's success rate
        x = names.index(method_name(method))
        ax.scatter([x] * len(group), [r["pc_success"] for r in group], color="k", s=8, zorder=3)
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate [%]")
    ax.set_title(title + " (bars: pooled episodes, 95% Wilson CI; dots: seeds)", fontsize=8)
    ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata={"Software": None})
    plt.close(fig)


def plot_axis(rows: list[dict], axis: str, path: Path) -> None:
    plt = _figure()
    values = list(dict.fromkeys(r["value"] for r in rows))
    # Up to four values fit the default width; more get room for their (wrapped) names.
    fig, ax = plt.subplots(figsize=(4.5 if len(values) <= 4 else 1.3 * len(values) + 1, 3.2))
    positions = {v: i for i, v in enumerate(values)}
    for (method,), group in grouped(rows, "method").items():
        by_value = grouped(group, "value")
        xs = [positions[v] for (v,) in by_value]
        ys = [np.mean([r["pc_success"] for r in g]) for g in by_value.values()]
        es = [np.std([r["pc_success"] for r in g]) for g in by_value.values()]
        ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=method_name(method))
    # Long category names (e.g. "binary, probe = exploration") wrap instead of overlapping.
    ax.set_xticks(range(len(values)), [textwrap.fill(str(v), 16) for v in values])
    ax.set_xlabel(axis)
    ax.set_ylabel("success rate [%]\n(mean ± std over seeds)", fontsize=8)
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120, metadata={"Software": None})
    plt.close(fig)
