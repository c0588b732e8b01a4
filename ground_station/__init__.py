"""Ground-station side of the simulator: the study's metrics, evaluation, comparison study and reports.

- :mod:`ground_station.metrics`: trajectories -> the paper's metrics (used in-process and over MAVLink);
- :mod:`ground_station.evaluation`: fly a policy (or the scripted pilot) in P2D / Course3D, record trajectories;
- :mod:`ground_station.study`: the comparison study's presets, units, resumable runs (process pool or Ray);
- :mod:`ground_station.report`: the study's report (the paper's tables and figures beside ours);
- :mod:`ground_station.stats`: mean, std and t confidence intervals; :mod:`ground_station.paper_data`: the
  paper's numbers; :mod:`ground_station.plots`: the figures.
"""
