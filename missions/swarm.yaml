# A large flock in simulation only: sim://, LPS-like shared estimates, an arena sized for up to 1000 drones.
# `cfflock sim missions/swarm.yaml --drones 100|300|1000`. The start grid is generated for any size
# (cfflock.mission.layout): >= 0.64 m apart, inside the fence, clear of the obstacles.
#
# Sized for separation at 1000 drones (docs/performance.md, "Separation at scale"): with the paper's
# weights (w_tar 150, w_sep 9) the target term packs a large flock ever tighter (median nearest neighbour
# 0.46 m at 100 drones, 0.36 m at 300) and a 5 m ceiling pressed it against the floor and the ceiling; the
# true closest pair fell to 0.13 m (100), 0.02 m (300) and 0.008 m (1000). A weaker pull and a stronger
# push (w_tar 20, w_sep 80: ~0.8 m) in a 12 m high arena keep it >= 0.17 m at 100, 300 and 1000.
mission:
  name: swarm
  description: "Simulation-only large flock: a route past three cylinders"
  source: "cfflock's scaling scenario (docs/performance.md, \"Scaling to 1000 drones\")"

flock:
  size: 100
  uri_template: "sim://{i}"
  id_template: "cf{i:04d}"
  hover_z: 2.0
  z_alternate: 0.4
  jitter: 0.15

controller:
  type: spc
  preset: A
  params: {w_tar: 20.0, w_sep: 80.0}  # spacing for LPS-grade positioning at scale (see the header)
  rate_hz: 20

radio:
  setpoints: stream            # the paper's LLC models follow position set-points (docs/mock.md)
  log_rate_hz: 20

timeline:
  - {t: 0.0,  action: takeoff, height: 2.0, duration: 4.0}
  - {t: 5.0,  action: goto_start, duration: 3.0}
  - {t: 9.0,  action: enable_controller}
  - {t: 10.0, action: set_target, target: [0.0, 0.0, 6.0]}
  - {t: 20.0, action: metrics_start}
  - {t: 25.0, action: set_target, target: [12.0, 0.0, 6.0]}
  - {t: 55.0, action: set_target, target: [12.0, 12.0, 6.0]}
  - {t: 85.0, action: metrics_stop}
  - {t: 88.0, action: land, duration: 4.0}

obstacles:
  - {x: 6.0, y: 3.0, radius: 0.3}
  - {x: 17.0, y: 6.0, radius: 0.3}
  - {x: 9.0, y: 9.0, radius: 0.3}

geofence:
  min: [-13.0, -13.0, 0.0]
  max: [30.0, 30.0, 12.0]     # a 1000-drone flock at ~0.8 m is ~11 m across in every direction
  margin: 0.5
  outside_tolerance: 0.3
  on_breach: land_drone

safety:
  watchdog: true              # as the published grid was flown (docs/results.md); labs fly without it
  r_safety: 0.06
  comp_thr: 25.0              # a 1000-drone flock is ~12 m across: comp_max grows with N^(1/3)
  max_step: 3.0
  link_timeout_s: 0.3

sim:
  llc: A
  seed: 0
  # one shared estimate per drone (paper-style per-observer noise is (n, n, 3)); sigma 0.05 m, not the
  # lab's 0.1 m: at 1000 drones one drone's 0.1 m error reaches 0.3-0.4 m on two axes for ~1 s somewhere in
  # every flight (4 sigma), which no spacing SPC keeps absorbs (true pair 0.096 m, estimates 0.50 m apart)
  noise: {mode: lps, sigma: 0.05}
  loss: 0.0
