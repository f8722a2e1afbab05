"""Learned source dynamics F_s: x_{k+1} ~ F_s(x_k, u_k)  (paper eqs. 21-22).

Two regressions, both fitted by minimising the squared prediction error L = (x_hat - x)^2
(eq. 22) on a batch of source samples (x_k, u_k, x_{k+1}):

- `LinearDynamics`: ordinary (optionally ridge) least squares, x_hat = A x + B u + c. This is
  what the paper uses for the cart-pole (200 samples) and the prosthesis (50 samples).
- `MLPDynamics`: a small torch MLP for sources where a linear model is too coarse.

Both predict on batches of numpy arrays and save to / load from the project's npz format.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .guard import HeldOut
from .io import load_npz, save_npz

__all__ = ["DynamicsModel", "LinearDynamics", "MLPDynamics", "MLPConfig", "load_dynamics"]


def _as_batch(name: str, a: np.ndarray, dim: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ValueError(f"{name} has shape {a.shape}: expected (batch, {dim})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return a


def _check_samples(x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> tuple[np.ndarray, ...]:
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    x_next = np.asarray(x_next, dtype=np.float64)
    if u.ndim == 1:
        u = u[:, None]
    if x.ndim != 2 or x_next.shape != x.shape or u.ndim != 2 or u.shape[0] != x.shape[0]:
        raise ValueError(
            f"samples have shapes x {x.shape}, u {u.shape}, x_next {x_next.shape}: expected "
            "x (n, state_dim), u (n, action_dim), x_next (n, state_dim)"
        )
    for name, a in (("x", x), ("u", u), ("x_next", x_next)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"samples field {name!r} contains non-finite values")
    return x, u, x_next


class DynamicsModel(ABC):
    """A fitted model of the source task's transition function (eq. 21)."""

    kind: str = "abstract"
    state_dim: int
    action_dim: int

    @abstractmethod
    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Predicted next states for a batch: x (B, n), u (B, m) -> (B, n)."""

    @abstractmethod
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(settings, arrays) sufficient to rebuild the model."""

    @classmethod
    @abstractmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> DynamicsModel: ...

    def loss(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> float:
        """Mean squared prediction error over a batch (eq. 22, averaged)."""
        x, u, x_next = _check_samples(x, u, x_next)
        return float(np.mean(np.sum((self.predict(x, u) - x_next) ** 2, axis=1)))

    def save(self, path: str | Path) -> Path:
        meta, arrays = self.to_arrays()
        return save_npz(path, f"dynamics/{self.kind}", meta, arrays)


class LinearDynamics(DynamicsModel):
    """x_hat = W [x; u; 1], fitted by least squares (ridge when `ridge` > 0)."""

    kind = "linear"

    def __init__(self, weights: np.ndarray, state_dim: int, action_dim: int,
                 prediction_variance: np.ndarray | None = None,
                 change_moment: np.ndarray | None = None) -> None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (state_dim, state_dim + action_dim + 1):
            raise ValueError(f"weights have shape {weights.shape}, expected "
                             f"({state_dim}, {state_dim + action_dim + 1})")
        self.weights = weights
        self.prediction_variance = (None if prediction_variance is None
                                    else np.asarray(prediction_variance, dtype=np.float64).reshape(state_dim))
        """(n,) expected squared one-step error of each output on new samples from the source:
        RSS / (N - p) x (1 + p / N) of the fit (N samples, p parameters per output), or None."""
        self.change_moment = (None if change_moment is None
                              else np.asarray(change_moment, dtype=np.float64).reshape(state_dim))
        """(n,) mean of (x' - x)^2 over the fitted samples: the size of a typical source step, or None."""
        self.heldout: Any = None
        """`core.guard.HeldOut`: the fit's residuals on held-out source samples, where the fit
        computed them (the guard's allowance for a person's strides), or None."""
        self.state_dim = state_dim
        self.action_dim = action_dim
        self._wx = np.ascontiguousarray(weights[:, :state_dim].T)
        self._wu = np.ascontiguousarray(weights[:, state_dim:state_dim + action_dim].T)
        self._c = weights[:, -1].copy()

    @classmethod
    def fit(cls, x: np.ndarray, u: np.ndarray, x_next: np.ndarray, ridge: float = 0.0,
            incremental: bool = False, offset: bool = True) -> LinearDynamics:
        """Least-squares fit of (eq. 22) on samples (x_k, u_k, x_{k+1}).

        ``incremental``: the state coefficient is held at the identity and only B and c are fitted,
        x_hat = x + B u + c (a static plant under incremental actions, where the next state depends
        on the state only through where the actions have brought it: 1 + m parameters per output
        instead of 1 + n + m). ``offset`` False holds c at 0 (no change without an action).
        """
        x, u, x_next = _check_samples(x, u, x_next)
        n, m = x.shape[1], u.shape[1]
        cols = ([] if incremental else [x]) + [u] + ([np.ones((x.shape[0], 1))] if offset else [])
        phi = np.hstack(cols)
        target = x_next - x if incremental else x_next
        if ridge > 0:
            reg = ridge * np.eye(phi.shape[1])
            if offset:
                reg[-1, -1] = 0.0  # never shrink the offset
            w = np.linalg.solve(phi.T @ phi + reg, phi.T @ target).T
        else:
            w = np.linalg.lstsq(phi, target, rcond=None)[0].T
        if not offset:
            w = np.hstack([w, np.zeros((n, 1))])
        if incremental:
            w = np.hstack([np.eye(n), w])
        model = cls(w, n, m, change_moment=np.mean((x_next - x) ** 2, axis=0))
        N, p = x.shape[0], phi.shape[1]
        if N > p:
            rss = np.sum((x_next - model.predict_unchecked(x, u)) ** 2, axis=0)
            model.prediction_variance = rss / (N - p) * (1.0 + p / N)
        return model

    @property
    def A(self) -> np.ndarray:
        """(n, n) state coefficient."""
        return self.weights[:, :self.state_dim]

    @property
    def B(self) -> np.ndarray:
        """(n, m) action coefficient."""
        return self.weights[:, self.state_dim:self.state_dim + self.action_dim]

    @property
    def c(self) -> np.ndarray:
        """(n,) offset."""
        return self.weights[:, -1]

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = _as_batch("x", x, self.state_dim)
        u = _as_batch("u", u, self.action_dim)
        return x @ self._wx + u @ self._wu + self._c

    def predict_unchecked(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """`predict` without input validation, for inner rollout loops on trusted arrays."""
        return x @ self._wx + u @ self._wu + self._c

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays = {"weights": self.weights}
        meta: dict[str, Any] = {"state_dim": self.state_dim, "action_dim": self.action_dim}
        for k in ("prediction_variance", "change_moment"):
            if getattr(self, k) is not None:
                arrays[k] = getattr(self, k)
        if self.heldout is not None:  # the guard's calibration travels with the model
            arrays["heldout_moment"] = np.asarray(self.heldout.moment, dtype=np.float64)
            meta |= {"heldout_allowance": float(self.heldout.allowance),
                     "heldout_samples": int(self.heldout.samples)}
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> LinearDynamics:
        model = cls(arrays["weights"], int(meta["state_dim"]), int(meta["action_dim"]),
                    arrays.get("prediction_variance"), arrays.get("change_moment"))
        if "heldout_moment" in arrays:
            model.heldout = HeldOut(np.asarray(arrays["heldout_moment"], dtype=np.float64),
                                    float(meta["heldout_allowance"]), int(meta["heldout_samples"]))
        return model


@dataclass(frozen=True)
class MLPConfig:
    """Settings of the MLP regression."""

    hidden: int = 32
    """Hidden units per layer (tanh)."""
    layers: int = 2
    """Number of hidden layers."""
    epochs: int = 2000
    """Full-batch Adam steps."""
    lr: float = 1e-2
    """Adam learning rate."""
    weight_decay: float = 1e-5
    """L2 penalty on the weights."""
    residual: bool = True
    """Predict x_{k+1} - x_k (easier for slowly varying states) and add x_k back."""


class MLPDynamics(DynamicsModel):
    """A small torch MLP regression of F_s, inputs and outputs standardised from the fit data."""

    kind = "mlp"

    def __init__(self, state_dim: int, action_dim: int, config: MLPConfig = MLPConfig(),
                 seed: int = 0) -> None:
        import torch  # noqa: PLC0415 - torch loads only where an MLP is used (seconds a process)

        self.state_dim = state_dim
        self.action_dim = action_dim
        self.config = config
        gen = torch.Generator().manual_seed(seed)
        dims = [state_dim + action_dim] + [config.hidden] * config.layers + [state_dim]
        mods: list[torch.nn.Module] = []
        for i in range(len(dims) - 1):
            lin = torch.nn.Linear(dims[i], dims[i + 1], dtype=torch.float64)
            bound = 1.0 / np.sqrt(dims[i])
            with torch.no_grad():
                lin.weight.uniform_(-bound, bound, generator=gen)
                lin.bias.uniform_(-bound, bound, generator=gen)
            mods.append(lin)
            if i < len(dims) - 2:
                mods.append(torch.nn.Tanh())
        self.net = torch.nn.Sequential(*mods)
        self.in_mean = np.zeros(state_dim + action_dim)
        self.in_std = np.ones(state_dim + action_dim)
        self.out_mean = np.zeros(state_dim)
        self.out_std = np.ones(state_dim)

    @classmethod
    def fit(cls, x: np.ndarray, u: np.ndarray, x_next: np.ndarray, config: MLPConfig = MLPConfig(),
            seed: int = 0) -> MLPDynamics:
        """Minimise the mean of (eq. 22) with full-batch Adam."""
        import torch  # noqa: PLC0415

        x, u, x_next = _check_samples(x, u, x_next)
        model = cls(x.shape[1], u.shape[1], config, seed)
        inp = np.hstack([x, u])
        out = x_next - x if config.residual else x_next
        model.in_mean, model.in_std = inp.mean(0), inp.std(0) + 1e-8
        model.out_mean, model.out_std = out.mean(0), out.std(0) + 1e-8
        ti = torch.from_numpy((inp - model.in_mean) / model.in_std)
        to = torch.from_numpy((out - model.out_mean) / model.out_std)
        opt = torch.optim.Adam(model.net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        for _ in range(config.epochs):
            opt.zero_grad()
            loss = torch.mean((model.net(ti) - to) ** 2)
            loss.backward()
            opt.step()
        return model

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        x = _as_batch("x", x, self.state_dim)
        u = _as_batch("u", u, self.action_dim)
        return self.predict_unchecked(x, u)

    def predict_unchecked(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        import torch  # noqa: PLC0415

        inp = (np.hstack([x, u]) - self.in_mean) / self.in_std
        with torch.no_grad():
            y = self.net(torch.from_numpy(inp)).numpy()
        y = y * self.out_std + self.out_mean
        return x + y if self.config.residual else y

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays = {f"p{i}": p.detach().numpy().copy() for i, p in enumerate(self.net.parameters())}
        arrays.update(in_mean=self.in_mean, in_std=self.in_std, out_mean=self.out_mean,
                      out_std=self.out_std)
        meta = {"state_dim": self.state_dim, "action_dim": self.action_dim,
                "config": asdict(self.config)}
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> MLPDynamics:
        import torch  # noqa: PLC0415

        model = cls(int(meta["state_dim"]), int(meta["action_dim"]), MLPConfig(**meta["config"]))
        with torch.no_grad():
            for i, p in enumerate(model.net.parameters()):
                p.copy_(torch.from_numpy(arrays[f"p{i}"]))
        for name in ("in_mean", "in_std", "out_mean", "out_std"):
            setattr(model, name, arrays[name])
        return model


_MODELS: dict[str, type[DynamicsModel]] = {"linear": LinearDynamics, "mlp": MLPDynamics}


def dynamics_from_arrays(kind: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> DynamicsModel:
    if kind not in _MODELS:
        raise ValueError(f"dynamics kind = {kind!r} is not allowed: choose one of {sorted(_MODELS)}")
    return _MODELS[kind].from_arrays(meta, arrays)


def load_dynamics(path: str | Path) -> DynamicsModel:
    """Load a model written by `DynamicsModel.save`."""
    header, arrays = load_npz(path)
    kind = str(header.get("kind", ""))
    if not kind.startswith("dynamics/"):
        raise ValueError(f"{str(path)!r} holds {kind!r}, not a dynamics model")
    return dynamics_from_arrays(kind.split("/", 1)[1], header, arrays)
