"""
Figures of the deep-clustering experiments (matplotlib, headless): t-SNE of the latents (paper Figs. 8-9), images
decoded from each cluster (Fig. 10) and the dynamic-classes curves (Fig. 12).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - matplotlib is in the "plots" extra
        raise ImportError("Plots need matplotlib: pip install 'sb3-melts[plots]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def tsne_embedding(latents: np.ndarray, seed: int | None = 0, max_points: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """
    2-D t-SNE of latent vectors (a random subset when there are more than ``max_points``).

    :param latents: (N, D) latents
    :param seed: seed of the subset and of t-SNE
    :param max_points: largest number of points embedded
    :return: ``(embedding (M, 2), indices (M,))`` of the embedded points
    """
    from sklearn.manifold import TSNE

    latents = np.asarray(latents, dtype=np.float64)
    if latents.ndim != 2 or latents.shape[0] < 2:
        raise ValueError(f"t-SNE needs (N >= 2, D) latents, got shape {latents.shape}")
    rng = np.random.default_rng(seed)
    idx = np.arange(latents.shape[0])
    if idx.size > max_points:
        idx = np.sort(rng.choice(idx, max_points, replace=False))
    perplexity = float(min(30.0, max(2.0, (idx.size - 1) / 3.0)))
    emb = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(latents[idx])
    return emb, idx


def _scatter(ax: Any, emb: np.ndarray, colours: np.ndarray, title: str, plt: Any) -> None:
    values = np.unique(colours)
    cmap = plt.get_cmap("tab10" if values.size <= 10 else "tab20" if values.size <= 20 else "nipy_spectral")
    for i, v in enumerate(values):
        m = colours == v
        colour = cmap(i % cmap.N) if values.size <= 20 else cmap(i / max(values.size - 1, 1))
        ax.scatter(emb[m, 0], emb[m, 1], s=4, color=colour, label=str(v))
    ax.set_title(title)
    ax.set_xticks([])
    ax.set_yticks([])
    if values.size <= 20:
        ax.legend(markerscale=3, fontsize=6, loc="best", ncol=2)


def plot_tsne(
    latents: np.ndarray,
    path: str | os.PathLike,
    labels: np.ndarray | None = None,
    clusters: np.ndarray | None = None,
    title: str = "",
    seed: int | None = 0,
) -> Path:
    """
    t-SNE of the latents, one panel coloured by true label (Fig. 8) and one by cluster (Fig. 9).

    :param latents: (N, D) latents
    :param path: PNG file to write
    :param labels: (N,) true labels (panel skipped when ``None``)
    :param clusters: (N,) cluster ids (panel skipped when ``None``)
    :param title: figure title
    :param seed: seed of t-SNE
    :return: the path written
    """
    panels = [(name, arr) for name, arr in (("true label", labels), ("cluster", clusters)) if arr is not None]
    if not panels:
        raise ValueError("plot_tsne needs labels or clusters to colour the points")
    emb, idx = tsne_embedding(latents, seed)
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 5), squeeze=False)
    for ax, (name, arr) in zip(axes[0], panels, strict=True):
        arr = np.asarray(arr)
        _scatter(ax, emb, arr[idx], f"coloured by {name} ({np.unique(arr).size})", plt)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_cluster_samples(
    samples: dict[int, np.ndarray],
    path: str | os.PathLike,
    weights: np.ndarray | None = None,
    title: str = "",
    max_clusters: int = 30,
) -> Path:
    """
    A grid of decoded images, one row per cluster (Fig. 10).

    :param samples: cluster -> (n, 1, H, W) images, e.g. from ``model.sample()``
    :param path: PNG file to write
    :param weights: (K,) cluster weights to print next to each row
    :param title: figure title
    :param max_clusters: rows shown at most (the first ones of ``samples``)
    :return: the path written
    """
    if not samples:
        raise ValueError("plot_cluster_samples needs at least one cluster of samples")
    items = list(samples.items())[:max_clusters]
    n_cols = max(v.shape[0] for _, v in items)
    plt = _pyplot()
    fig, axes = plt.subplots(len(items), n_cols, figsize=(0.9 * n_cols + 1.0, 0.9 * len(items) + 0.6), squeeze=False)
    for row, (cluster, images) in enumerate(items):
        for col in range(n_cols):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
            if col < images.shape[0]:
                ax.imshow(images[col, 0], cmap="gray", vmin=0.0, vmax=1.0)
        label = f"k={cluster}" if weights is None else f"k={cluster}\n{100 * weights[cluster]:.1f}%"
        axes[row, 0].set_ylabel(label, rotation=0, ha="right", va="center", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.4 / fig.get_figheight()))
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_dynamic_classes(
    curves: dict[str, list[dict[str, Any]]], path: str | os.PathLike, title: str = "", std: dict[str, Any] | None = None
) -> Path:
    """
    Test accuracy (many-to-one and Hungarian) and K per epoch for every method, with the class count (Fig. 12).

    :param curves: method -> per-epoch dicts with ``epoch``, ``n_classes``, ``many_to_one_accuracy``,
        ``hungarian_accuracy`` and ``n_clusters`` (the output of ``experiments.dynamic_classes``, or seed means)
    :param path: PNG file to write
    :param title: figure title
    :param std: optional method -> {key: per-epoch spread} drawn as bands
    :return: the path written
    """
    if not curves:
        raise ValueError("plot_dynamic_classes needs at least one method's curve")
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    keys = (("many_to_one_accuracy", "test accuracy, many-to-one"), ("hungarian_accuracy", "test accuracy, Hungarian"))
    first = next(iter(curves.values()))
    epochs = np.array([r["epoch"] for r in first])
    n_classes = np.array([r["n_classes"] for r in first])
    for i, (method, rows) in enumerate(curves.items()):
        colour = plt.get_cmap("tab10")(i % 10)
        ep = np.array([r["epoch"] for r in rows])
        for ax, (key, _) in zip(axes[:2], keys, strict=True):
            y = np.array([r[key] for r in rows])
            ax.plot(ep, y, color=colour, label=method, lw=1.6 if method == "dpmm-vae" else 1.0)
            if std and method in std and key in std[method]:
                s = np.asarray(std[method][key])
                ax.fill_between(ep, y - s, y + s, color=colour, alpha=0.15)
        axes[2].plot(ep, [r["n_clusters"] for r in rows], color=colour, label=method, lw=1.6 if method == "dpmm-vae" else 1.0)
    axes[2].step(epochs, n_classes, where="post", color="k", ls="--", label="classes seen")
    for ax, (_, name) in zip(axes[:2], keys, strict=True):
        ax.set_ylabel(name)
        ax.set_ylim(0.0, 1.02)
    axes[2].set_ylabel("number of clusters K")
    for ax in axes:
        ax.set_xlabel("epoch")
        for e in epochs[1:][np.diff(n_classes) != 0]:
            ax.axvline(e - 0.5, color="grey", lw=0.6, ls=":")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[2].legend(fontsize=8)
    fig.suptitle(title or "Dynamic classes: 3 -> 5 -> 7 -> 10 digits")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
