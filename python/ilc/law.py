"""The learning law (3): ``u_{i+1}(k) = u_i(k) + L(k) e_i(k+1)``, k = 0..n-1, with
``e_i = y_d - y_i``. The law uses the error one step ahead: u(k) first moves y(k+1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _core, _validate
from .errors import DivergenceError


@dataclass(frozen=True, eq=False)
class LearningLaw:
    """Law (3) with gain ``learning_gain``: an (r, m) array L, the same at every k, or an
    (n, r, m) array of L(k), k = 0..n-1. Columns follow the order of the outputs y."""

    learning_gain: Any

    def __post_init__(self) -> None:
        a = _validate.array("learning_gain", self.learning_gain)
        if a.ndim not in (2, 3) or 0 in a.shape:
            raise _validate.DimensionError(
                f"learning_gain: expected an (r, m) or (n, r, m) array, got shape {a.shape}"
            )
        if a is self.learning_gain:  # the caller's own array: keep a copy
            a = a.copy()
        # Read-only, so that it stays as checked: runs then only check its shape.
        a.flags.writeable = False
        object.__setattr__(self, "learning_gain", a)

    def _native(self) -> _core.Law:
        """The Rust law, built once per (immutable) law object."""
        cached = self.__dict__.get("_compiled")
        if cached is None:
            cached = _core.Law.p_type(self.learning_gain)
            object.__setattr__(self, "_compiled", cached)
        return cached

    def __getstate__(self) -> dict:
        # The Rust law is rebuilt after unpickling.
        return {k: v for k, v in self.__dict__.items() if k != "_compiled"}

    @property
    def time_varying(self) -> bool:
        return self.learning_gain.ndim == 3

    @property
    def shape(self) -> tuple[int, int]:
        """(r, m)."""
        r, m = self.learning_gain.shape[-2:]
        return r, m

    def gain_at(self, k: int) -> np.ndarray:
        """L(k)."""
        k = _validate.integer("k", k)
        if self.time_varying and k >= self.learning_gain.shape[0]:
            raise _validate.ParameterError(f"k: the gain is given for k = 0..{self.learning_gain.shape[0] - 1}, got k = {k}")
        return self.learning_gain[k] if self.time_varying else self.learning_gain

    def checked_gain(self, n: int) -> np.ndarray:
        """The gain, checked for a horizon of n steps."""
        r, m = self.shape
        n = _validate.integer("n", n, minimum=1)
        g = self.learning_gain  # finite since __post_init__, and read-only
        if g.ndim == 3:
            _validate.check_shape("learning_gain", g, (n, r, m), "(n, r, m) for a time-varying L(k)")
        return g

    def update(self, u: Any, e: Any) -> np.ndarray:
        """u_{i+1} from u_i of shape (r, n) and e_i of shape (m, n+1)."""
        r, m = self.shape
        u = _validate.array("u", u, (r, None), "(r, n)")
        n = u.shape[1]
        e = _validate.array("e", e, (m, n + 1), "(m, n+1)")
        out = _core.update(self.checked_gain(n), np.ascontiguousarray(u.T), np.ascontiguousarray(e.T))
        if not np.isfinite(out).all():  # finite u, L and e whose u + L e overflows
            k = int(np.argwhere(~np.isfinite(out))[0][0])
            raise DivergenceError(f"update: the next input is not finite at k = {k} (u + L(k) e(k+1) overflows)", step=k)
        return out.T
