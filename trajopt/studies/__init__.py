"""The paper's studies over many seeded random networks, run on Dask.

:mod:`~trajopt.studies.definitions` is the registry of studies (the paper's figures of
sections 3 to 7), :mod:`~trajopt.studies.engine` turns them into tasks, caches their
results and runs them on a ``distributed`` cluster, :mod:`~trajopt.studies.report`
draws the figures and writes ``report.md`` (:mod:`~trajopt.studies.fleet_report` the
section of a study over the fleet size, :mod:`~trajopt.studies.fleet` where its UAVs fly;
:mod:`~trajopt.studies.altitude` and :mod:`~trajopt.studies.altitude_report` the study "does
altitude pay" and its section; :mod:`~trajopt.studies.city_report` that of the city study,
:mod:`~trajopt.studies.city` its networks).
:func:`reproduce` does all three; it is ``trajopt reproduce`` on the command line.
"""

# The fleet size's and the city's report sections register themselves in
# report.AXIS_SECTIONS, the altitude study's in report.STUDY_SECTIONS.
from trajopt.studies import altitude_report, city_report, fleet_report  # noqa: F401
from trajopt.studies.definitions import STUDIES, Study, Variant, get_study
from trajopt.studies.engine import (
    COLUMNS,
    SweepConfig,
    SweepResult,
    build_tasks,
    code_version,
    run_studies,
    run_task,
    task_key,
)
from trajopt.studies.report import reproduce, write_report

__all__ = [
    "COLUMNS",
    "STUDIES",
    "Study",
    "SweepConfig",
    "SweepResult",
    "Variant",
    "build_tasks",
    "code_version",
    "get_study",
    "reproduce",
    "run_studies",
    "run_task",
    "task_key",
    "write_report",
]
