"""The warnings of ``ilc`` about a plant, a law or a run. A leaf (it imports nothing of
``ilc``), so that the runs, the theory and the logs can all warn without importing one
another; the documented names are :mod:`ilc.theory`'s (``ilc.theory.ConditionWarning``
etc.), which re-exports them."""


class ConditionWarning(UserWarning):
    """Condition (4) or assumption A3 fails, or the theorem gives no bound."""


class TransientWarning(UserWarning):
    """Before a run: law (3)'s learning transient, predicted from the lifted view, grows
    the error beyond the run's factor of the first trial's (see :class:`~ilc.theory.Transient`)."""


class ReachabilityWarning(UserWarning):
    """Before a run: the reference is not reachable, law (3) comes to rest with an error
    floor (:attr:`~ilc.theory.Transient.floor`)."""


class RegionWarning(ConditionWarning):
    """A run's state left the region over which the constants of the proof and
    condition (4) were estimated (see :class:`~ilc.run.RegionExit`)."""


class FilterWarning(UserWarning):
    """A Q-filter design (:func:`~ilc.design.q_cutoff`) whose cutoff lies below most of the
    first trial's error energy: Q keeps the law from learning it."""
