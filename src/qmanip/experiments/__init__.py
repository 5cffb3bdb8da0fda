"""The paper's evaluation as data (specs), a resumable runner, a Parquet store, figures and a report.

Dependencies point one way: this package uses the library; the library never imports it.
"""

from qmanip.experiments.grid import Row, Unit, UnitOptions
from qmanip.experiments.report import summary_table, write_report
from qmanip.experiments.runner import reproduce
from qmanip.experiments.specs import SPECS, Spec, register_spec, spec_names, units_for
from qmanip.experiments.store import Store

__all__ = ["SPECS", "Spec", "Row", "Unit", "UnitOptions", "Store", "register_spec", "reproduce", "spec_names",
           "summary_table", "units_for", "write_report"]
