"""Flight logs (MCAP, Foxglove-ready); docs/logging.md is the user's view. The rooms, each importing only
those listed before it:

    foxglove  Foxglove schema documents and message builders (pure)
    schema    the format: version, topics, JSON schemas and conventions, per-drone statistics (DroneStats)
    fleet     format 2's per-tick columns (/fleet, /estimates) and their per-drone figures (FleetStats)
    fastjson  the same two messages as bytes in one compiled pass (numba; the writing side only)
    writer    Recorder, the writer thread the flight loop logs into
    live      LiveServer, Tee: the run over the Foxglove WebSocket protocol (--live)
    records   MCAP records parsed strictly at the byte level (damage shows up at the record it is in)
    salvage   one pass over a file: through the CRC-checked index, or record by record over damage
    reader    decoded messages of a finished, unfinished or damaged file, values cross-checked; load, stream
    summary   the analysis of a run: summarize(path), list_runs(dir)
    repair    repair(path, out): an indexed copy of what is readable
    playback  frames(path) for the dashboard
    render    rich tables and summary text
    plots     plot(path, out_png)
    command   replay_command(args), the CLI half of ``cfflock replay``
"""
