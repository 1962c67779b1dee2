"""``softsense data inspect``: a summary of a store and a picture of its contents, for every
kind of store (grasp stores have a ``label``; motion stores have restarts, iterations and a
task ``loss`` instead)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .store import open_dataset


def summarize(path: str) -> dict:
    """Kind, completeness, label statistics (grasp) or loss statistics (motion) and
    per-channel reading ranges."""
    store = open_dataset(path)
    done = store.done_mask()
    out = {
        "path": path,
        "kind": store.kind,
        "items": store.items,
        "done": int(done.sum()),
        "fields": {n: f.as_json() for n, f in store.fields.items()},
        "settings": store.settings,
    }
    if done.any() and "label" in store.fields:
        labels = store.load("label")[done]
        if store.kind == "grasp-shape":
            classes = store.meta.get("classes", [])
            out["class_counts"] = {c: int(np.sum(labels == k)) for k, c in enumerate(classes)}
        else:
            out["label_range"] = [float(labels.min()), float(labels.max())]
    if done.any() and "loss" in store.fields:
        loss = store.load("loss")[done]
        out["loss_range"] = [float(loss.min()), float(loss.max())]
        if "restart" in store.fields:
            out["restarts"] = int(np.unique(store.load("restart")[done]).size)
    if done.any() and "readings" in store.fields:
        r = store.load("readings")[done]
        names = store.meta.get("channels", [f"c{k}" for k in range(r.shape[-1])])
        out["channels"] = {
            n: {
                "min": float(r[..., k].min()),
                "max": float(r[..., k].max()),
                "std": float(r[..., k].std()),
            }
            for k, n in enumerate(names)
        }
    return out


def picture(path: str, out: str | Path) -> Path:
    """Plot the mean |strain| per frame (one line per class, label half, or motion restart) and
    the label distribution (grasp) or the loss per iteration of each restart (motion); writes a
    PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    store = open_dataset(path)
    done = store.done_mask()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    if done.any():
        r = store.load("readings")[done]
        strain = np.abs(r[..., : r.shape[-1] // 2]).mean(axis=(2, 3))  # (items, T)
        if "label" in store.fields:
            labels = store.load("label")[done]
            groups = _label_groups(store, labels)
            axes[1].hist(labels, bins=20)
            axes[1].set_xlabel("label")
        else:
            groups = _motion_panel(store, done, axes[1])
        for name, sel in groups:
            if sel.any():
                axes[0].plot(strain[sel].mean(axis=0), label=name)
        axes[0].set_xlabel("frame")
        axes[0].set_ylabel("mean |strain| over sensors")
        axes[0].legend(fontsize=8)
    axes[0].set_title(f"{store.kind}: {int(done.sum())}/{store.items} items")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _label_groups(store, labels: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Grasp items by class (shape) or by the half of the label range (stiffness)."""
    if store.kind == "grasp-shape":
        return [(c, labels == k) for k, c in enumerate(store.meta.get("classes", []))]
    q = np.quantile(labels, [0, 0.5, 1])
    return [
        (f"log10 E < {q[1]:.1f}", labels < q[1]),
        (f"log10 E >= {q[1]:.1f}", labels >= q[1]),
    ]


def _motion_panel(store, done: np.ndarray, ax) -> list[tuple[str, np.ndarray]]:
    """Draw the task loss per iteration of each restart on ``ax``; returns the done items
    grouped by restart (masks over the done items)."""
    restart = store.load("restart")[done] if "restart" in store.fields else np.zeros(done.sum())
    iteration = (
        store.load("iteration")[done] if "iteration" in store.fields else np.arange(done.sum())
    )
    loss = store.load("loss")[done] if "loss" in store.fields else None
    groups = []
    for r in np.unique(restart):
        sel = restart == r
        groups.append((f"restart {int(r)}", sel))
        if loss is not None:
            order = np.argsort(iteration[sel])
            ax.plot(iteration[sel][order], loss[sel][order], marker="o", label=f"restart {int(r)}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("task loss")
    return groups
