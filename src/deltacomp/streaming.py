"""Compatibility alias of :mod:`deltacomp.tolerance.streaming` (the streaming statistics of the
Monte Carlo: mergeable moments, the log-binned histogram, Clopper-Pearson intervals and the
progress bar), where the code now lives."""

from .tolerance.streaming import (  # noqa: F401
    LogHistogram,
    Progress,
    __all__,
    block_moments,
    clopper_pearson,
    combine_moments,
    merge_moments,
)
