"""Tables for the terminal: the paper's Table I of predictive records (one renderer for every
command that prints it)."""

from __future__ import annotations

from typing import Any

from rich import box
from rich.table import Table


def _table_metrics() -> list[Any]:
    """The registered predictive metrics, the ranking ones first (the columns of every Table I)."""
    from hirlbench.plugin import manager

    reg = manager.get_registry()
    return reg.ranking("predictive") + [m for m in reg.metrics_of("predictive") if m.rank is None]


def short_label(metric: Any) -> str:
    """A metric's name in Table I: its column label without the parenthesis, else its name in words."""
    return metric.label.split(" (")[0] if metric.label else metric.name.replace("_", " ")


def table_one(records: list[dict], protocol: str) -> Table:
    """The paper's Table I for one protocol's predictive records (``hirlbench evaluate`` and
    ``hirlbench run`` print this one table): per-class precision/recall/F1/support, the
    predictive metrics under each model's name."""
    first = records[0]
    table = Table(
        title=f"Table I - protocol {protocol}",
        caption=(
            f"dataset {first['dataset']} ({first['dataset_sha256'][:12]}), seed {first['seed']}, "
            + (f"cross-fitted over {first['folds']} folds of participants (out-of-fold scores), "
               f"train {first['n_train']:,} rows / {first['n_train_participants']} participants per fold, "
               if first.get("folds") else f"train {first['n_train']:,} rows / {first['n_train_participants']} participants, ")
            + f"test {first['n_test']:,} rows / {first['n_test_participants']} participants"
        ),
        title_justify="left",
        caption_justify="left",
        box=box.SIMPLE_HEAD,
    )
    table.add_column("Model", overflow="fold", min_width=15)
    table.add_column("Class", no_wrap=True)
    for col in ("Precision", "Recall", "F1", "Support"):
        table.add_column(col, justify="right", no_wrap=True)
    for i, rec in enumerate(records):
        if i:
            table.add_section()
        kind = {"generator": " (ceiling)", "constant_rate": " (baseline)"}.get(rec["teacher"], " (reference)")
        name = f"{rec['teacher']}{kind}" if rec.get("reference") else rec["teacher"]
        scores = [f"{short_label(m)} {rec[m.name]:.{m.digits}f}" for m in _table_metrics() if m.name in rec]
        if rec.get("fold_macro_f1_sd") is not None and scores:
            scores[0] += f"; folds sd {rec['fold_macro_f1_sd']:.2f}"
        if rec.get("nll") is not None:
            scores.append(f"nll {rec['nll']:.3f}, brier {rec['brier']:.3f}")
        if rec.get("content_valence_agreement") is not None:
            scores.append(f"valence agreement {rec['content_valence_agreement']:.3f}")
        model = [f"[bold]{name}[/]", *(f"[dim]{line}[/]" for line in scores)]
        for label, (cls, row) in zip(model, rec["per_class"].items()):
            table.add_row(
                label, cls, f"{row['precision']:.2f}", f"{row['recall']:.2f}", f"{row['f1']:.2f}", f"{row['support']:,}"
            )
    return table
