"""Analyses of trained runs, beyond their scores: Fig. 7 / App. D.3's α̂ against the RTG distribution around
fixed states (:func:`alpha_rtg_view`, per run: :func:`fig7_rows`), measured with Spearman's rank correlation."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..util import files
from ..util.plots import png as _png
from ..util.plots import pyplot as _pyplot
from .tables import _spec

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from ..data.trajectories import Dataset
    from ..run.api import Agent


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n−1, tied values sharing their average rank."""
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
    return (np.bincount(inv, weights=ranks) / counts)[inv]


def spearman(x: ArrayLike, y: ArrayLike) -> float:
    """Spearman's rank correlation (Pearson's of the tie-averaged ranks); NaN when either side is constant."""
    rx, ry = _ranks(np.asarray(x)), _ranks(np.asarray(y))
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = np.sqrt((rx * rx).sum() * (ry * ry).sum())
    return float((rx * ry).sum() / den) if den > 0 else float("nan")


def alpha_rtg_view(agent: Agent, dataset: Dataset, n_panels: int = 4, n_anchors: int = 300, k: int = 64,
                   max_states: int = 50_000, seed: int = 0) -> tuple[dict, bytes]:
    """Fig. 7 / App. D.3 for one trained run: α̂ against the RTG distribution around fixed states.

    Around each anchor state s (the ``k`` dataset states nearest to it, normalised), the panels scatter the
    first principal component of the neighbours' actions against their RTG, titled with α̂(s), for
    ``n_panels`` anchors spread over α̂'s range. Over ``n_anchors`` random anchors it measures what the
    paper reads off the figure — lower α̂ where the RTG fluctuates more — as Spearman correlations of α̂(s)
    with the neighbours' RTG std and with their mean R̂ − V(s') (the expectile gap Eq. 3 trains on)."""
    import torch

    from ..data.trajectories import FlatData

    spec, ln = agent.spec, agent.learner
    flat = FlatData(dataset, agent.normalizer, spec.data.rtg_scale, spec.data.reward_scale, spec.data.frame_stack)
    rng = np.random.default_rng(seed)
    idx = flat.step_index
    if len(idx) > max_states:
        idx = np.sort(rng.choice(idx, max_states, replace=False))
    obs = flat.observations(idx)
    with torch.no_grad():
        o = torch.as_tensor(obs, device=ln.device)
        alpha = np.concatenate([ln.alpha_hat(o[i:i + 4096]).cpu().numpy() for i in range(0, len(o), 4096)])
        has_v = hasattr(ln, "vnet")
        v = np.concatenate([ln.vnet(o[i:i + 4096]).cpu().numpy().reshape(-1) for i in range(0, len(o), 4096)]) \
            if has_v else None
    rtg = flat.rtg[idx].astype(np.float64)
    act = flat.act[idx].astype(np.float64).reshape(len(idx), -1)
    x = obs.reshape(len(idx), -1).astype(np.float32)

    def neighbours(i: int) -> np.ndarray:
        d = ((x - x[i]) ** 2).sum(1)
        return np.argpartition(d, min(k, len(d) - 1))[:k]

    anchors = rng.choice(len(idx), min(n_anchors, len(idx)), replace=False)
    a_alpha, a_std, a_gap = [], [], []
    for i in anchors:
        nb = neighbours(i)
        a_alpha.append(alpha[i])
        a_std.append(rtg[nb].std())
        if v is not None:
            a_gap.append(float(np.mean(rtg[nb] - v[nb])))
    stats = {"anchors": len(anchors), "k": k, "states": len(idx),
             "spearman_alpha_vs_rtg_std": spearman(a_alpha, a_std),
             "spearman_alpha_vs_mean_rtg_minus_v": spearman(a_alpha, a_gap) if has_v else None,
             "alpha_mean": float(alpha.mean()), "alpha_std": float(alpha.std())}
    if v is not None:  # per transition: does α̂(s) separate returns below V(s) (suboptimal continuations) from the rest?
        gap = rtg - v
        q = np.quantile(gap, [0.25, 0.5, 0.75])
        bins = np.digitize(gap, q)
        stats.update(spearman_alpha_vs_rtg_minus_v_states=spearman(alpha, gap),
                     alpha_by_gap_quartile=[float(alpha[bins == b].mean()) if (bins == b).any() else float("nan")
                                            for b in range(4)])

    plt = _pyplot()
    order = np.argsort(alpha)
    picks = [order[int(q * (len(order) - 1))] for q in np.linspace(0.02, 0.98, n_panels)]
    fig, axes = plt.subplots(1, n_panels, figsize=(3.0 * n_panels, 2.8), sharey=True)
    for ax, i in zip(np.atleast_1d(axes), picks, strict=True):
        nb = neighbours(i)
        a = act[nb] - act[nb].mean(0)
        pc = np.linalg.svd(a, full_matrices=False)[2][0] if a.shape[1] > 1 else np.ones(1)
        ax.scatter(a @ pc, rtg[nb] * spec.data.rtg_scale, s=8, alpha=0.7)
        ax.set_title(f"α̂ = {alpha[i]:.3f}, RTG std {rtg[nb].std() * spec.data.rtg_scale:.3g}", fontsize=8)
        ax.set_xlabel("actions, 1st principal component", fontsize=8)
    np.atleast_1d(axes)[0].set_ylabel("RTG")
    fig.suptitle(f"{spec.suite}/{spec.task} {spec.variant.name}: α̂ and the RTG around {n_panels} states "
                 f"(Spearman α̂ vs RTG std {stats['spearman_alpha_vs_rtg_std']:.2f})", fontsize=9)
    fig.tight_layout()
    return stats, _png(fig, 120)


def fig7_rows(summaries: list[dict], out: Path) -> tuple[list[dict], list[Path]]:
    """Fig. 7 for every run of ``summaries`` (``collect_summaries``) with a learned α̂ (qdffdt, dffdt; one figure
    per run, from its checkpoint and its dataset, which must be present locally): a row of
    :func:`alpha_rtg_view`'s statistics per run and ``fig7_<suite>_<task>_<label>_seed<k>.png``."""
    from ..data.sources import load_dataset
    from ..run.api import load

    rows, paths = [], []
    for sm in summaries:
        if _spec(sm)["variant"]["alpha"] != "learned":
            continue
        agent = load(sm["_dir"])
        stats, png = alpha_rtg_view(agent, load_dataset(agent.spec, agent.suite, allow_collect=False))
        path = files.under(out, f"fig7_{sm['suite']}_{sm['task']}_{sm['label']}_seed{sm['seed']}.png".replace("/", "-"),
                          what="plot name (from summary.json)")
        files.atomic_write_bytes(path, png)
        paths.append(path)
        rows.append({"suite": sm["suite"], "task": sm["task"], "run": sm["label"], "seed": str(sm["seed"]),
                     "α̂ mean": f"{stats['alpha_mean']:.4f}", "α̂ std": f"{stats['alpha_std']:.4f}",
                     "Spearman(α̂, RTG std)": f"{stats['spearman_alpha_vs_rtg_std']:.3f}",
                     "Spearman(α̂, R̂ − V)": f"{stats['spearman_alpha_vs_mean_rtg_minus_v']:.3f}",
                     "Spearman(α̂, R̂ − V), states": f"{stats['spearman_alpha_vs_rtg_minus_v_states']:.3f}",
                     "α̂ by R̂ − V quartile (low → high)": " / ".join(f"{a:.3f}"
                                                                       for a in stats["alpha_by_gap_quartile"]),
                     "anchors × k": f"{stats['anchors']} × {stats['k']}", "figure": path.name})
    return rows, paths

