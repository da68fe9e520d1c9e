"""The controller arithmetic the tuned FLC is verified with: what the firmware will run.

:func:`final_bank` builds, for ``P`` controller descriptions, the controller
that runs their exact firmware arithmetic side by side on ``P x m`` runs.
"""

from __future__ import annotations

from twsbr.tuning.population import FloatFLCBank

__all__ = ["final_bank"]


def final_bank(descriptions):
    """Controllers of ``descriptions`` on contiguous blocks of the batch."""
    return FloatFLCBank.from_descriptions(list(descriptions), subdiv=8)


final_bank.arithmetic = "float"
