# A large flock in simulation only: sim://, lps noise, an arena sized for up to 1000 drones.
# `cfflock sim missions/swarm.yaml --drones 100|300|1000`. The start grid is generated for any size
# (cfflock.mission.layout): >= 0.64 m apart, inside the fence, clear of the obstacles.
mission:
  name: swarm
  description: "Simulation-only large flock: a route past three cylinders"
  source: "cfflock issue 15"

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
  rate_hz: 20

radio:
  log_rate_hz: 20

timeline:
  - {t: 0.0,  action: takeoff, height: 2.0, duration: 4.0}
  - {t: 5.0,  action: goto_start, duration: 3.0}
  - {t: 9.0,  action: enable_controller}
  - {t: 10.0, action: set_target, target: [0.0, 0.0, 2.0]}
  - {t: 20.0, action: metrics_start}
  - {t: 25.0, action: set_target, target: [12.0, 0.0, 2.0]}
  - {t: 55.0, action: set_target, target: [12.0, 12.0, 2.0]}
  - {t: 85.0, action: metrics_stop}
  - {t: 88.0, action: land, duration: 4.0}

obstacles:
  - {x: 6.0, y: 3.0, radius: 0.3}
  - {x: 17.0, y: 6.0, radius: 0.3}
  - {x: 9.0, y: 9.0, radius: 0.3}

geofence:
  min: [-13.0, -13.0, 0.0]
  max: [30.0, 30.0, 5.0]
  margin: 0.5
  outside_tolerance: 0.3
  on_breach: land_drone

safety:
  r_safety: 0.06
  comp_thr: 25.0              # a 1000-drone lattice is ~20 m across: comp_max grows with sqrt(N)
  max_step: 3.0
  link_timeout_s: 0.3

sim:
  llc: A
  seed: 0
  noise: {mode: lps}          # one shared estimate per drone (paper-style per-observer noise is (n, n, 3))
  loss: 0.0
