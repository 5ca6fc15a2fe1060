# The mission behind tests/data/log-v1.0.mcap: three drones, one obstacle, a short flock (about 15 s).
mission:
  name: mini3
  description: "3 drones take off, flock past an obstacle, land: a small fixture log"

drones:
  - {id: cf01, uri: radio://0/80/2M/E7E7E7E701, initial_position: [-0.5, -0.5, 0.0]}
  - {id: cf02, uri: radio://0/80/2M/E7E7E7E702, initial_position: [ 0.5, -0.5, 0.0]}
  - {id: cf03, uri: radio://0/80/2M/E7E7E7E703, initial_position: [ 0.0,  0.5, 0.0]}

controller:
  type: spc
  preset: hardware
  params:
    w_obs: 12.0
  rate_hz: 20

radio:
  log_rate_hz: 20
  connect_timeout_s: 10
  positioning: tdoa3

timeline:
  - {t: 0.0,  action: takeoff, height: 1.2, duration: 2.0}
  - {t: 2.5,  action: enable_controller}
  - {t: 2.5,  action: set_target, target: [0.0, 1.0, 1.4]}
  - {t: 3.0,  action: metrics_start}
  - {t: 8.0,  action: set_target, target: [0.0, -0.5, 1.2]}
  - {t: 11.0, action: metrics_stop}
  - {t: 11.0, action: land, duration: 2.0}

obstacles:
  - {x: 0.6, y: 0.6, radius: 0.15}

geofence:
  min: [-2.5, -2.5, 0.0]
  max: [2.5, 2.5, 2.8]
  margin: 0.2
  outside_tolerance: 0.3
  on_breach: land_drone

safety:
  r_safety: 0.06
  comp_thr: 4.0
  max_step: 0.5
  link_timeout_s: 0.3
  battery_launch_v: 3.8
  battery_land_v: 3.3
  battery_critical_v: 3.1

sim:
  llc: A
  seed: 1
  noise: {mode: lps, sigma: 0.10, tau: 0.3, outlier_rate: 0.005, bias: 0.04}
  latency: {observation_s: 0.02, setpoint_s: 0.02, jitter_s: 0.01}
  loss: 0.01
