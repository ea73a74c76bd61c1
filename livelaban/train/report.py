"""The training report shown: the saliency and accuracy-vs-inputs plots (paper Figs. 3 and 4) and the markdown
tables of `docs/model.md` (the paper's Table 4 layout), both from the report dict `train` returns."""

from __future__ import annotations

from pathlib import Path

from livelaban.output.events import FACTORS
from livelaban.train.extras import require


def plot_report(report: dict, directory) -> list:
    """Write the saliency plot (paper Fig. 3) and the accuracy-vs-inputs curve (Fig. 4) as PNGs; return paths."""
    matplotlib = require("matplotlib")
    matplotlib.use("Agg")
    plt = require("matplotlib.pyplot")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    for f in FACTORS:
        ax.semilogy(report["factors"][f]["saliency_sorted"], label=f)
    ax.set_xlabel("feature rank")
    ax.set_ylabel("saliency (share of total)")
    ax.set_title("Ruck saliency, sorted (cf. paper Fig. 3)")
    ax.legend()
    fig.tight_layout()
    paths.append(directory / "model-saliency.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    for f in FACTORS:
        fr = report["factors"][f]
        (line,) = ax.plot(fr["curve_counts"], fr["curve_accuracy"], marker=".", label=f)
        ax.plot([fr["n_inputs"]], [fr["curve_accuracy"][fr["curve_counts"].index(fr["n_inputs"])]], "o",
                color=line.get_color(), mfc="none", ms=10)
    ax.set_xlabel("number of most salient inputs")
    ax.set_ylabel("validation balanced accuracy")
    ax.set_title("Accuracy vs inputs; circles: chosen (cf. paper Fig. 4)")
    ax.legend()
    fig.tight_layout()
    paths.append(directory / "model-fig4.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths


def report_tables(report: dict) -> str:
    """The report as markdown: the paper's Table 4 layout, the perturbation check, inputs per factor."""
    acc = report["accuracy"]
    rows = [*FACTORS, "average"]
    pct = lambda v: f"{100 * v:.1f} %"  # noqa: E731
    def accuracy_table(heads: list[str], keys: list[str]) -> list[str]:
        lines = ["| factor | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
        return lines + [f"| {r} | " + " | ".join(pct(acc[r][k]) for k in keys) + " |" for r in rows]

    out = accuracy_table(["static, training", "static, held-out", "variant, training", "variant, held-out"],
                         ["static_train", "static_test", "variant_train", "variant_test"])
    out += [""] + accuracy_table(
        ["static, held-out exact", "static, held-out ±5", "variant, held-out exact", "variant, held-out ±5",
         "variant ±5, own takes only"],
        ["static_test", "static_test_perturbed", "variant_test", "variant_test_perturbed", "own_variant_test_perturbed"])
    out += [
        "",
        "| factor | candidates | inputs (Fig. 4 apex) | after PCA 95 % | hidden units | weight decay | top features |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in FACTORS:
        fr = report["factors"][f]
        top = ", ".join(f"`{n}`" for n in fr["top_features"][:3])
        out.append(f"| {f} | {fr['n_candidates']} | {fr['n_inputs']} | {fr['n_pca']} | {fr['n_hidden']} | "
                   f"{fr.get('l2', 0):g} | {top} |")
    out += ["", "| inputs | " + " | ".join(str(c) for c in report["factors"][FACTORS[0]]["curve_counts"]) + " |",
            "|---|" + "---|" * len(report["factors"][FACTORS[0]]["curve_counts"])]
    for f in FACTORS:
        fr = report["factors"][f]
        out.append(f"| {f} | " + " | ".join(f"{100 * v:.1f}" for v in fr["curve_accuracy"]) + " |")
    return "\n".join(out) + "\n"
