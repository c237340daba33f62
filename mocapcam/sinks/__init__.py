"""Result sinks: Rerun recordings (`rerun_sink`) and MCAP logs with Foxglove schemas (`mcap_sink`).

Import the submodules directly (`from mocapcam.sinks.rerun_sink import RerunSink`) so that a
run writing only one kind of output does not import the other library.
"""
