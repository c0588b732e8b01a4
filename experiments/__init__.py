"""The experiment pipeline, offline (no MAVLink): evaluation, the comparison study and its report.

- :mod:`experiments.evaluation`: fly a policy (or the scripted pilot) in P2D / Course3D for K
  episodes and record them (:mod:`flightsim.episode`, :mod:`flightsim.metrics`);
- :mod:`experiments.study`: the comparison study's presets (``presets/compare_*.toml``), units and
  resumable runs (process pool or Ray);
- :mod:`experiments.report`: the study's report (the paper's tables and figures beside ours);
- :mod:`experiments.stats`: mean, std and t confidence intervals; :mod:`experiments.paper_data`: the
  paper's numbers (``paper/*.csv``); :mod:`experiments.plots`: the figures.
"""
