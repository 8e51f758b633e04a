"""Analysis of recorded runs: functions of arrays and a robot, never of a live bench.

* :mod:`hil.analysis.vibration` — the paper's Table 2 statistics, spectra, the 10–30 Hz band;
* :mod:`hil.analysis.report` — the demo's T- vs S-curve report (JSON, Markdown, plots);
* :mod:`hil.analysis.study_model` — the physics the study is checked against, mode measurement;
* :mod:`hil.analysis.study_report` — the study's console summary, Markdown report and plots.

The study command itself (planning and running the sweep on benches) is :mod:`hil.study`.
"""
