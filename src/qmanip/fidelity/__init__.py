"""The paper's text against the authors' code, as one typed record a run carries: a
:class:`Fidelity` (:mod:`.labels`), the label parsed once into how the domain is built
(:class:`DomainFidelity`, :mod:`.variants`) and how the learner runs and is evaluated
(:class:`Protocol`, :mod:`.protocol`), with each departure of the code on its own."""

from qmanip.fidelity.labels import DEPARTURES, Fidelity, baseline_fidelity, fidelity
from qmanip.fidelity.protocol import Protocol, protocol
from qmanip.fidelity.variants import PAPER, PUBLISHED, REFERENCE, DomainFidelity, Task, domain_fidelity

__all__ = ["Fidelity", "fidelity", "DomainFidelity", "domain_fidelity", "Task", "PAPER", "REFERENCE", "PUBLISHED",
           "Protocol", "protocol", "DEPARTURES", "baseline_fidelity"]
