"""Realistic IST recordings with known truth, and the acceptance judgement applied to them.

:mod:`realistic.generator` builds the recordings, :mod:`realistic.flow` the
irregular breathing waveforms, :mod:`realistic.layouts` writes them the ways
laboratories export, and :mod:`realistic.acceptance` runs the analysis and
judges its outcome.
"""
