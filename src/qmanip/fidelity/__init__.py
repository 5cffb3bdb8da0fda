"""The paper's text against the authors' code: domain variants (:mod:`.variants`), the learning
and evaluation protocol (:mod:`.protocol`), and the labels that name a pair of them, with each
departure alone (:mod:`.labels`)."""

from qmanip.fidelity.labels import DEPARTURES, baseline_fidelity, fidelity
from qmanip.fidelity.protocol import Protocol, protocol
from qmanip.fidelity.variants import PAPER, PUBLISHED, REFERENCE, Task, Variant, variant

__all__ = ["Variant", "Task", "PAPER", "REFERENCE", "PUBLISHED", "variant", "Protocol", "protocol", "DEPARTURES",
           "fidelity", "baseline_fidelity"]
