"""The networks, built bottom-up from a config dataclass; no I/O here (nanoGPT's model.py).

- :class:`PaperCNN`: the paper's Table 3 LeNet on 3x224x224 colour scalograms.
- :class:`ProductionCNN`: ours, a few input planes, a small conv stack with BatchNorm and global
  pooling instead of the paper's 44944x120 dense layer.
- :class:`RBFNet`: the paper's comparison, Gaussian units on a pooled feature vector with a
  linear read-out (centres from k-means, read-out by least squares: see ``fit_rbf``).

A checkpoint stores ``NetConfig`` as a dict; :func:`build_net` rebuilds the module from it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

N_CLASSES = 7


@dataclass
class NetConfig:
    arch: str  # "paper" | "production" | "rbf"
    in_planes: int
    height: int
    width: int
    n_classes: int = N_CLASSES
    # production
    widths: tuple[int, ...] = (16, 32, 64)
    stem_stride: int = 1  # stride of the first conv (2 quarters the cost of everything after it)
    dropout: float = 0.5
    # rbf
    pool: tuple[int, int] = (8, 16)  # the feature tensor is average-pooled to (planes, *pool)
    n_centres: int = 140

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["widths"] = list(self.widths)
        d["pool"] = list(self.pool)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetConfig:
        known = {f.name for f in fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        d["widths"] = tuple(d.get("widths", (16, 32, 64)))
        d["pool"] = tuple(d.get("pool", (8, 16)))
        return cls(**d)


class PaperCNN(nn.Module):
    """Table 3: C1 6@5x5, P1 2x2, C2 16@5x5, P2 2x2, F1 120 (dropout 0.5), F2 84 (dropout 0.5), F3 7."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.c1 = nn.Conv2d(cfg.in_planes, 6, 5)
        self.c2 = nn.Conv2d(6, 16, 5)
        h = ((cfg.height - 4) // 2 - 4) // 2
        w = ((cfg.width - 4) // 2 - 4) // 2
        self.f1 = nn.Linear(16 * h * w, 120)  # 16 * 53 * 53 = 44944 at 224x224
        self.f2 = nn.Linear(120, 84)
        self.f3 = nn.Linear(84, cfg.n_classes)
        self.drop = nn.Dropout(0.5)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.max_pool2d(F.relu(self.c1(x)), 2)
        x = F.max_pool2d(F.relu(self.c2(x)), 2)
        x = torch.flatten(x, 1)
        x = self.drop(F.relu(self.f1(x)))
        x = self.drop(F.relu(self.f2(x)))
        return self.f3(x)


class ConvBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, pool: bool, stride: int = 1) -> None:
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(),
        ]
        if pool:
            layers.append(nn.MaxPool2d(2))
        super().__init__(*layers)


class ProductionCNN(nn.Module):
    """Conv 3x3 + BN + ReLU blocks, 2x2 max-pool after all but the last, then global average and
    global max pooling side by side (a spike is a local maximum: averaging alone dilutes it) and
    one dense layer."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        blocks = []
        cin = cfg.in_planes
        for i, w in enumerate(cfg.widths):
            blocks.append(
                ConvBlock(cin, w, pool=i < len(cfg.widths) - 1, stride=cfg.stem_stride if i == 0 else 1)
            )
            cin = w
        self.features = nn.Sequential(*blocks)
        self.drop = nn.Dropout(cfg.dropout)
        self.head = nn.Linear(2 * cin, cfg.n_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.features(x)
        mean, peak = x.mean(dim=(2, 3)), x.amax(dim=(2, 3))
        # = head(cat(mean, peak)), as two products: in the exported graph each input gets its own
        # INT8 scale (the mean features are much smaller than the peaks: one shared scale would leave
        # them too few levels and flip test windows' classes against fp32)
        c = self.head.in_features // 2  # a constant (mean.shape[1] exports as Shape/Gather/Slice ops run every call)
        w = self.head.weight
        return F.linear(self.drop(mean), w[:, :c]) + F.linear(self.drop(peak), w[:, c:], self.head.bias)


class RBFNet(nn.Module):
    """Average-pool the feature tensor to a vector v, standardise it, then Gaussian units
    exp(-|v - c_k|^2 / (2 s_k^2)) and a linear read-out. Buffers are filled by ``fit_rbf``."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.pool = tuple(cfg.pool)
        d = cfg.in_planes * cfg.pool[0] * cfg.pool[1]
        self.register_buffer("mean", torch.zeros(d))
        self.register_buffer("scale", torch.ones(d))
        self.register_buffer("centres", torch.zeros(cfg.n_centres, d))
        self.register_buffer("inv_2s2", torch.ones(cfg.n_centres))
        self.out = nn.Linear(cfg.n_centres, cfg.n_classes)

    def vector(self, x: torch.Tensor) -> torch.Tensor:
        v = torch.flatten(F.adaptive_avg_pool2d(x, self.pool), 1)
        return (v - self.mean) / self.scale

    def activations(self, x: torch.Tensor) -> torch.Tensor:
        v = self.vector(x)
        d2 = (v * v).sum(1, keepdim=True) - 2 * v @ self.centres.T + (self.centres * self.centres).sum(1)
        return torch.exp(-d2.clamp_min(0) * self.inv_2s2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.activations(x))


def build_net(cfg: NetConfig) -> nn.Module:
    nets: dict[str, type[nn.Module]] = {"paper": PaperCNN, "production": ProductionCNN, "rbf": RBFNet}
    try:
        return nets[cfg.arch](cfg)
    except KeyError:
        raise ValueError(f"unknown architecture {cfg.arch!r}: expected one of {', '.join(nets)}") from None


def n_params(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


@dataclass
class KMeansResult:
    centres: np.ndarray
    assign: np.ndarray
    inertia: float = field(default=0.0)


def kmeans(v: np.ndarray, k: int, rng: np.random.Generator, iters: int = 50) -> KMeansResult:
    """Plain Lloyd's algorithm with k-means++ seeding (numpy, float64)."""
    n = len(v)
    k = min(k, n)
    centres = [v[rng.integers(n)]]
    d2 = ((v - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centres.append(v[rng.choice(n, p=p)])
        d2 = np.minimum(d2, ((v - centres[-1]) ** 2).sum(1))
    c = np.array(centres)
    assign = np.zeros(n, int)
    for _ in range(iters):
        dist = (v * v).sum(1)[:, None] - 2 * v @ c.T + (c * c).sum(1)[None, :]
        new = dist.argmin(1)
        if _ > 0 and np.array_equal(new, assign):
            break
        assign = new
        for j in range(k):
            members = v[assign == j]
            if len(members):
                c[j] = members.mean(0)
    dist = (v * v).sum(1)[:, None] - 2 * v @ c.T + (c * c).sum(1)[None, :]
    return KMeansResult(c, dist.argmin(1), float(dist.min(1).sum()))


@torch.no_grad()
def fit_rbf(net: RBFNet, x: torch.Tensor, y: np.ndarray, seed: int = 0, ridge: float = 1e-3) -> None:
    """Centres by k-means within each class (equal share), widths from each centre's members
    (RMS distance, floored at the median), read-out weights by ridge least squares on one-hot
    targets."""
    rng = np.random.default_rng(seed)
    v = torch.flatten(F.adaptive_avg_pool2d(x, net.pool), 1).double().numpy()
    mean, scale = v.mean(0), v.std(0) + 1e-6
    v = (v - mean) / scale
    classes = np.unique(y)
    k_total = net.centres.shape[0]
    per = [k_total // len(classes) + (1 if i < k_total % len(classes) else 0) for i in range(len(classes))]
    centres, widths = [], []
    for c, k in zip(classes, per):
        vc = v[y == c]
        km = kmeans(vc, k, rng)
        for j in range(len(km.centres)):
            m = vc[km.assign == j]
            widths.append(np.sqrt(((m - km.centres[j]) ** 2).sum(1).mean()) if len(m) > 1 else np.nan)
        centres.append(km.centres)
    cen = np.concatenate(centres)
    w = np.array(widths)
    floor = np.nanmedian(w)
    w = np.where(np.isnan(w) | (w < 0.5 * floor), floor, w)
    if len(cen) != net.out.in_features:  # fewer windows than centres in some class
        net.out = nn.Linear(len(cen), net.out.out_features)
    net.mean.copy_(torch.from_numpy(mean))
    net.scale.copy_(torch.from_numpy(scale))
    net.centres.resize_(len(cen), cen.shape[1]).copy_(torch.from_numpy(cen))
    net.inv_2s2.resize_(len(w)).copy_(torch.from_numpy(1.0 / (2 * w**2)))
    phi = net.activations(x).double().numpy()
    phi1 = np.concatenate([phi, np.ones((len(phi), 1))], 1)
    target = np.eye(net.out.out_features)[y]
    a = phi1.T @ phi1 + ridge * len(phi1) * np.eye(phi1.shape[1])
    sol = np.linalg.solve(a, phi1.T @ target)
    net.out.weight.copy_(torch.from_numpy(sol[:-1].T))
    net.out.bias.copy_(torch.from_numpy(sol[-1]))
