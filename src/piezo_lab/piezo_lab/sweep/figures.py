"""Figures of a sweep: the distribution of a metric, and the metric against each swept input.
Points are grouped (and coloured) by controller when the sweep has several."""
from __future__ import annotations

from pathlib import Path

import numpy as np

METRIC = 'rms_error_nm'


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _groups(records: list, metric: str) -> dict[str, list]:
    out: dict[str, list] = {}
    for r in records:
        if r is not None and metric in r['metrics']:
            out.setdefault(str(r['inputs'].get('controller', '')), []).append(r)
    return out


def _log(values: np.ndarray) -> bool:
    v = values[np.isfinite(values) & (values > 0)]
    return v.size > 1 and v.max() / v.min() > 100


def distribution(records: list, path: Path, metric: str = METRIC, title: str = '') -> Path:
    """Histogram of ``metric`` per controller (log bins when it spans > 2 decades)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    groups = _groups(records, metric)
    allv = np.array([r['metrics'][metric] for g in groups.values() for r in g], dtype=float)
    allv = allv[np.isfinite(allv)]
    log = _log(allv)
    if allv.size:
        lo, hi = allv.min(), allv.max()
        bins = (np.geomspace(lo, hi, 31) if log
                else np.linspace(lo, hi if hi > lo else lo + 1.0, 31))
        for name, g in groups.items():
            v = np.array([r['metrics'][metric] for r in g], dtype=float)
            ax.hist(v[np.isfinite(v)], bins=bins, alpha=0.6,
                    label=f'{name} (n = {len(v)}, median {np.nanmedian(v):.3g})')
    if log:
        ax.set_xscale('log')
    ax.set_xlabel(metric)
    ax.set_ylabel('points')
    ax.set_title(title or f'distribution of {metric}')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def against_inputs(records: list, swept: list[str], path: Path, metric: str = METRIC) -> Path:
    """``metric`` against each swept input, one panel each (categories at integer places)."""
    plt = _plt()
    names = [s for s in swept if s not in ('sample',)] or ['sample']
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 2.6 * len(names)), squeeze=False)
    groups = _groups(records, metric)
    for ax, name in zip(axes[:, 0], names):
        cats: list = []
        for label, g in groups.items():
            xs = [r['inputs'].get(name) for r in g]
            ys = np.array([r['metrics'][metric] for r in g], dtype=float)
            if any(isinstance(x, str) for x in xs):
                for x in xs:
                    if x not in cats:
                        cats.append(x)
                xs = [cats.index(x) for x in xs]
            ax.plot(np.array(xs, dtype=float), ys, '.', alpha=0.7, label=label)
        if cats:
            ax.set_xticks(range(len(cats)), cats)
        elif _log(np.array([r['inputs'].get(name, np.nan) for g in groups.values()
                            for r in g], dtype=float)):
            ax.set_xscale('log')
        if _log(np.array([r['metrics'][metric] for g in groups.values() for r in g],
                         dtype=float)):
            ax.set_yscale('log')
        ax.set_xlabel(name)
        ax.set_ylabel(metric)
        if len(groups) > 1:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
