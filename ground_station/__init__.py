"""The MAVLink ground station: it flies the swarm's vehicles over MAVLink and records the flight.

- :mod:`ground_station.link`: one MAVLink link to the whole swarm (signing, routing by sysid);
- :mod:`ground_station.sequencer`: uploads each UAV's course as a mission, advances its checkpoints
  and records its trajectory (:class:`flightsim.episode.Trajectory`);
- :mod:`ground_station.tlog`: telemetry logs (.tlog) in simulated time;
- :mod:`ground_station.live`: the live status view.

The offline experiment pipeline (evaluation, study, report) is the :mod:`experiments` package.
"""
