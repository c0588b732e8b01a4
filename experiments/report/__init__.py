"""The comparison study's report: the paper's Tables 4-7 and A1-A7 with its numbers beside ours, Figs 6-9,
training curves, statistics over seeds and a generated summary; plus the raw CSV and JSON.

- :mod:`experiments.report.loading`: the finished units of a study (:class:`StudyData`);
- :mod:`experiments.report.tables`: every table (Markdown lines and rows), the rankings, the statistics;
- :mod:`experiments.report.figures`: Figs 6-9 and the training curves;
- :mod:`experiments.report.raw`: the raw CSV and JSON;
- :mod:`experiments.report.document`: report.md (:func:`build_report`).
"""

from experiments.report.document import build_report
from experiments.report.figures import figures
from experiments.report.loading import Cell, StudyData, Train
from experiments.report.raw import write_raw
from experiments.report.tables import convergence, rankings, training_stats

__all__ = [
    "Cell",
    "StudyData",
    "Train",
    "build_report",
    "convergence",
    "figures",
    "rankings",
    "training_stats",
    "write_raw",
]
