"""Sweep reports: tables with 95 % confidence intervals over seeds, plots, and a plain
statement of which differences are larger than the seed spread (Welch's t-test)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from scipy import stats

from .plots import _bin_order, mark_empty_bars, method_color, no_data, save, subplots
from .scoring import prf
from .sweep import rebuild_results


def ci95(x: np.ndarray) -> tuple[float, float, int]:
    """Mean and half-width of the 95 % t confidence interval of x (NaN-free), n."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return math.nan, math.nan, 0
    if n == 1:
        return float(x[0]), math.nan, 1
    return float(x.mean()), float(stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n)), n


def group_axes(df: pd.DataFrame) -> list[str]:
    """The axis columns a report groups by: every axis except the seed."""
    cols = [c for c in df.columns if c.startswith("axis.") and c != "axis.seed"
            and df[c].nunique(dropna=False) > 1]
    # keys moved together (one sweep axis with several keys) are one axis: keep the first
    out = []
    for c in cols:
        if not any(df.groupby(k)[c].nunique().max() == 1 and df.groupby(c)[k].nunique().max() == 1
                   for k in out):
            out.append(c)
    return out


def summary_table(df: pd.DataFrame, metric: str, methods: list[str]) -> pd.DataFrame:
    keys = group_axes(df)
    rows = []
    for vals, g in (df.groupby(keys, dropna=False) if keys else [((), df)]):
        vals = vals if isinstance(vals, tuple) else (vals,)
        row = dict(zip([k[5:] for k in keys], vals))
        for m in methods:
            mean, half, n = ci95(g[f"{metric}.{m}"].to_numpy())
            row[f"{m}"] = mean
            row[f"{m} ±95%"] = half
            row["seeds"] = n
        rows.append(row)
    return pd.DataFrame(rows)


def significant_differences(df: pd.DataFrame, metric: str, method: str) -> list[str]:
    """Sentences for every pair of groups differing in one axis whose difference in
    ``metric`` of ``method`` is larger than the seed spread (Welch's t-test, p < 0.05),
    and the count of those that are not."""
    keys = group_axes(df)
    if not keys:
        return []
    groups = {vals: g[f"{metric}.{method}"].dropna().to_numpy()
              for vals, g in df.groupby(keys, dropna=False)}
    digits = _digits(df, keys)
    out, same = [], 0
    for (a, xa), (b, xb) in itertools.combinations(groups.items(), 2):
        ta, tb = (a if isinstance(a, tuple) else (a,)), (b if isinstance(b, tuple) else (b,))
        if sum(u != v for u, v in zip(ta, tb)) != 1:
            continue                      # compare what-ifs that change one axis only
        if len(xa) < 2 or len(xb) < 2:
            continue
        if xa.std() == 0 and xb.std() == 0:   # no seed spread at all
            p = 0.0 if xa.mean() != xb.mean() else 1.0
        else:
            p = stats.ttest_ind(xa, xb, equal_var=False).pvalue
        if p < 0.05:
            hi, lo = (a, b) if xa.mean() > xb.mean() else (b, a)
            out.append(f"{metric} of {method}: {_label(keys, hi, digits)} is higher than "
                       f"{_label(keys, lo, digits)} by {abs(xa.mean() - xb.mean()):.3f} "
                       f"(p = {p:.2g}), larger than the seed spread")
        else:
            same += 1
    out.append(f"{metric} of {method}: {same} other pair(s) differ by less than the seed spread")
    return out


#: metrics whose every value lies in [0, 1]: their CI bars are clipped to it
BOUNDED = ("f1", "F1", "recall", "precision", "occluded_recall", "visible_recall")


def fmt_value(v, digits: int = 3) -> str:
    """An axis value as a label: ``digits`` significant digits for a float (never fewer
    than its integer part has, never in e-notation: 5.4554425309821815 -> "5.46",
    350.0 -> "350"), anything else as str()."""
    if isinstance(v, (float, np.floating)) and math.isfinite(v):
        if float(v).is_integer():
            return str(int(v))
        whole = len(str(int(abs(v)))) if abs(v) >= 1 else 0
        return np.format_float_positional(float(v), precision=max(digits, whole),
                                          unique=True, fractional=False, trim="-")
    return str(v)


def value_digits(values) -> int:
    """The fewest significant digits (>= 3) that keep distinct ``values`` distinct as
    labels (:func:`fmt_value`)."""
    vals = {v for v in values if not (isinstance(v, float) and math.isnan(v))}
    for d in range(3, 18):
        if len({fmt_value(v, d) for v in vals}) == len(vals):
            return d
    return 17


def _digits(df: pd.DataFrame, keys) -> dict[str, int]:
    return {k: value_digits(df[k].tolist()) for k in keys}


def _label(keys, vals, digits: dict[str, int] | None = None) -> str:
    vals = vals if isinstance(vals, tuple) else (vals,)
    return ", ".join(f"{k[5:]}={fmt_value(v, (digits or {}).get(k, 3))}"
                     for k, v in zip(keys, vals))


def _binned(out: Path, df: pd.DataFrame, field: str, method: str) -> dict:
    """Pooled P/R/F1 per bin (by_range / by_count) and group, from the run results."""
    keys = group_axes(df)
    digits = _digits(df, keys)
    res = {}
    for vals, g in (df.groupby(keys, dropna=False) if keys else [((), df)]):
        acc: dict[str, list[int]] = {}
        for rid in g.loc[g["status"] == "ok", "id"]:
            rec = json.loads((out / "runs" / rid / "result.json").read_text())
            for b, v in (rec["methods"].get(method, {}).get(field) or {}).items():
                a = acc.setdefault(b, [0, 0, 0])
                a[0] += v["tp"]
                a[1] += v["fp"]
                a[2] += v["fn"]
        res[_label(keys, vals, digits) or "all runs"] = {b: prf(*a)["f1"]
                                                         for b, a in acc.items()}
    return res


def make_report(sweep_dir: str | Path, methods: list[str] | None = None) -> Path:
    """Write DIR/report/: report.md (tables with CIs, significant differences) and
    plots (F1, spatial lag and occluded recall per group; F1 against vehicles in range
    and against range)."""
    out = Path(sweep_dir)
    df = rebuild_results(out)
    ok = df[df["status"] == "ok"]
    if ok.empty:
        raise ValueError(f"{out}: no finished runs to report")
    if methods is None:
        methods = sorted({c.split(".", 1)[1] for c in ok.columns if c.startswith("f1.")})
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    lines = [f"# Sweep report: {out.name}", "",
             f"{len(ok)} finished runs, {int((df['status'] == 'failed').sum())} failed, "
             f"{int((df['status'] == 'missing').sum())} not run; mean ± 95 % CI over seeds.", ""]
    for metric in ("f1", "spatial_lag_m", "occluded_recall", "recall", "precision"):
        t = summary_table(ok, metric, methods)
        lines += [f"## {metric}", "", t.to_markdown(index=False, floatfmt=".3f"), ""]
        _bar(rep / f"{metric}.png", t, methods, metric)
    if {"ghost_removal", "mmtunnel", "oracle"} <= set(methods):
        lines += headroom_section(ok, rep)
    lines += ["## Differences larger than the seed spread", ""]
    for metric in ("f1", "occluded_recall", "spatial_lag_m"):
        for m in methods:
            lines += [f"- {s}" for s in significant_differences(ok, metric, m)]
    for field, xlabel in (("by_count", "vehicles in range"), ("by_range", "range (m)")):
        curves = {m: _binned(out, ok, field, m) for m in methods}
        save(binned_figure(curves, xlabel)[0], rep / f"f1_{field}.png")
    (rep / "report.md").write_text("\n".join(lines) + "\n")
    return rep / "report.md"


def headroom_section(ok: pd.DataFrame, rep: Path) -> list[str]:
    """The error budget over a sweep (twin.budget): per group, F1 of ghost removal,
    mmtunnel and the oracle, and the headroom oracle - max(ghost removal, mmtunnel)
    per run, mean +- 95 % CI over seeds; headroom.png shows the three F1s."""
    df = ok.copy()
    df["f1.headroom"] = df["f1.oracle"] - np.fmax(df["f1.ghost_removal"], df["f1.mmtunnel"])
    shown = ["ghost_removal", "mmtunnel", "oracle"]
    t = summary_table(df, "f1", shown + ["headroom"])
    _bar(rep / "headroom.png", t.drop(columns=["headroom", "headroom ±95%"]), shown, "F1")
    return ["## Headroom of ghost correction (oracle F1 - max(ghost_removal, mmtunnel))", "",
            t.to_markdown(index=False, floatfmt=".3f"), ""]


def binned_figure(curves: dict[str, dict[str, dict]], xlabel: str):
    """F1 per bin of every method: one panel per method (sharing the F1 axis), one
    line per group (``curves[method][group][bin]``, from :func:`_binned`); a panel with
    no finite F1 says "no data". Returns (figure, axes array)."""
    methods = list(curves)
    bins = sorted({b for c in curves.values() for g in c.values() for b in g}, key=_bin_order)
    groups = list(dict.fromkeys(g for c in curves.values() for g in c))
    ncol = min(3, max(len(methods), 1))
    nrow = max(1, math.ceil(len(methods) / ncol))
    fig = Figure(figsize=(4.6 * ncol, 2.8 * nrow + 0.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, sharey=True, squeeze=False)).ravel()
    cycle = [f"C{i}" for i in range(10)]
    x = np.arange(len(bins))
    for ax, m in zip(axes, methods):
        ax.set_title(m, fontsize=9, color=method_color(m))
        ys = {g: np.array([curves[m].get(g, {}).get(b, np.nan) for b in bins], dtype=float)
              for g in groups}
        if not any(np.isfinite(y).any() for y in ys.values()):
            no_data(ax)
            continue
        for k, (g, y) in enumerate(ys.items()):
            ax.plot(x, y, marker="o", ms=3, lw=1, color=cycle[k % 10],
                    ls="-" if k < 10 else "--", label=g)
        ax.set_xticks(x, bins, fontsize=7, rotation=30 if len(bins) > 6 else 0)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(xlabel, fontsize=8)
    for ax in axes[len(methods):]:
        ax.set_visible(False)
    axes[0].set_ylabel("F1 (pooled over seeds)")
    if len(groups) > 1 or groups != ["all runs"]:
        handles = [Line2D([], [], color=cycle[k % 10], marker="o", ms=3,
                          ls="-" if k < 10 else "--", label=g) for k, g in enumerate(groups)]
        fig.legend(handles=handles, loc="outside lower center", fontsize=7, frameon=False,
                   ncol=min(len(groups), 4))
    return fig, axes


def group_labels(t: pd.DataFrame, methods: list[str]) -> list[str]:
    """One label per row of a :func:`summary_table`: its axis values, rounded
    (:func:`fmt_value`, as many digits as keep them distinct)."""
    cols = [k for k in t.columns if k not in methods and not k.endswith("±95%")
            and k != "seeds"]
    digits = {k: value_digits(t[k].tolist()) for k in cols}
    return [", ".join(fmt_value(r[k], digits[k]) for k in cols) or "all runs"
            for r in t.to_dict("records")]


def bar_figure(t: pd.DataFrame, methods: list[str], metric: str):
    """Mean per group and method with its 95 % CI (a :func:`summary_table`). The CI of
    a metric bounded to [0, 1] (:data:`BOUNDED`) is clipped to [0, 1]; a figure with
    no finite mean says "no data". Returns (figure, axes)."""
    labels = group_labels(t, methods)
    fig, ax = subplots(figsize=(min(18.0, max(6.0, 0.3 * len(labels) * len(methods) + 2)),
                                4.5))
    means = t[methods].to_numpy(float) if len(t) else np.zeros((0, len(methods)))
    if not np.isfinite(means).any():
        no_data(ax)
        ax.set_title(metric)
        return fig, ax
    w = 0.8 / len(methods)
    x = np.arange(len(labels))
    for i, m in enumerate(methods):
        mean = t[m].to_numpy(float)
        half = t[f"{m} ±95%"].to_numpy(float)
        half = np.where(np.isfinite(half), half, 0.0)
        lo, hi = mean - half, mean + half
        if metric in BOUNDED:
            lo, hi = np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)
        err = np.where(np.isfinite(mean), np.vstack([mean - lo, hi - mean]), 0.0)
        ax.bar(x + i * w, mean, w, yerr=err, capsize=2, label=m, color=method_color(m),
               error_kw={"lw": 0.8})
        if metric in BOUNDED:
            mark_empty_bars(ax, x + i * w, mean)
    ax.set_xticks(x + 0.4 - w / 2, labels, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(metric)
    axes_names = [k for k in t.columns if k not in methods and not k.endswith("±95%")
                  and k != "seeds"]
    ax.set_xlabel(", ".join(axes_names), fontsize=8)
    if metric in BOUNDED:
        ax.set_ylim(0, 1.05)     # a CI clipped at 1 shows its cap
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)
    ax.set_title(f"{metric}: mean and 95 % CI over seeds"
                 + (" (clipped to [0, 1])" if metric in BOUNDED else ""), fontsize=9)
    fig.tight_layout()
    return fig, ax


def _bar(path: Path, t: pd.DataFrame, methods: list[str], metric: str) -> None:
    save(bar_figure(t, methods, metric)[0], path)
