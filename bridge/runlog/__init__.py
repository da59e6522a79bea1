"""The rerun run log: what both PCs log about a run, into ONE rerun recording.

Why this lives in ``bridge``: the simulator-pc and the system-pc are two processes (two hosts in
the paper's set-up) that log into the same recording, so a run is inspected as one timeline: the
rendered frame next to the noisy frame the System-PC saw, the marks it found, the command it sent
and the EPS's answer. Sharing one recording is a contract between the two sides like the video
header and the DBC; ``bridge`` holds what both sides share, neither package imports the other.

The modules, in the order a run meets them:

* `bridge.runlog.entities`: the shared names (application id, timelines, roles, entity paths);
* `bridge.runlog.config`: `RunLogConfig`, where and how densely one process logs, and the CLI
  options (the same ``recording_id`` on both sides);
* `bridge.runlog.log`: `RunLog`, what each process logs per frame, rate-limited and buffered;
* `bridge.runlog.blueprint`: the view layout;
* `bridge.runlog.merge`: the part files after the run, merged into one verified ``.rrd``;
* `bridge.runlog.readback`: reading a recording back (rows per entity, views);
* `bridge.runlog.cli`: ``python -m bridge.runlog merge|verify|summary``;
* `bridge.runlog.analytics`: rerun's analytics off, before any of them imports rerun.
"""
