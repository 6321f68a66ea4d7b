"""The closed-loop harness: the runtime driven against the simulated devices (lock-step in one process, realtime
across two), the runs behind ``hexplore sim`` / ``hexplore bench explore``, their output files, the benchmark's
observable ceiling and the ``sim`` / ``demo`` commands."""
