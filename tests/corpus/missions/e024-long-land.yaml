mission:
  name: hover9
  description: 3x3 take-off, flock hover, three target moves inside the fence, land
    (about a minute)
  source: hardware parameters of Brandstaetter et al. 2022 (eps 0.025, N* 3, global
    neighbourhood)
drones:
- id: cf01
  uri: radio://0/80/2M/E7E7E7E701
  initial_position:
  - -0.5
  - -0.5
  - 0.0
- id: cf02
  uri: radio://0/80/2M/E7E7E7E702
  initial_position:
  - 0.0
  - -0.5
  - 0.0
- id: cf03
  uri: radio://0/80/2M/E7E7E7E703
  initial_position:
  - 0.5
  - -0.5
  - 0.0
- id: cf04
  uri: radio://1/90/2M/E7E7E7E704
  initial_position:
  - -0.5
  - 0.0
  - 0.0
- id: cf05
  uri: radio://1/90/2M/E7E7E7E705
  initial_position:
  - 0.0
  - 0.0
  - 0.0
- id: cf06
  uri: radio://1/90/2M/E7E7E7E706
  initial_position:
  - 0.5
  - 0.0
  - 0.0
- id: cf07
  uri: radio://2/100/2M/E7E7E7E707
  initial_position:
  - -0.5
  - 0.5
  - 0.0
- id: cf08
  uri: radio://2/100/2M/E7E7E7E708
  initial_position:
  - 0.0
  - 0.5
  - 0.0
- id: cf09
  uri: radio://2/100/2M/E7E7E7E709
  initial_position:
  - 0.5
  - 0.5
  - 0.0
controller:
  type: spc
  preset: hardware
  params:
    w_obs: 12.0
  rate_hz: 20
radio:
  setpoints: go_to
  go_to_s: 0.25
  log_rate_hz: 20
  connect_timeout_s: 10
  positioning: tdoa3
timeline:
- t: 0.0
  action: takeoff
  height: 1.2
  duration: 3.0
- t: 4.0
  action: enable_controller
- t: 4.0
  action: set_target
  target:
  - 0.0
  - 0.0
  - 1.4
- t: 10.0
  action: metrics_start
- t: 20.0
  action: set_target
  target:
  - 0.0
  - 1.0
  - 1.4
- t: 35.0
  action: set_target
  target:
  - 1.0
  - 0.0
  - 1.4
- t: 50.0
  action: set_target
  target:
  - 0.0
  - 0.0
  - 1.4
- t: 62.0
  action: metrics_stop
- t: 62.0
  action: land
  duration: 1000000.0
geofence:
  min:
  - -2.5
  - -2.5
  - 0.0
  max:
  - 2.5
  - 2.5
  - 2.8
  margin: 0.2
  outside_tolerance: 0.3
  on_breach: land_drone
safety:
  watchdog: false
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
  noise:
    mode: lps
    sigma: 0.1
    tau: 0.3
    outlier_rate: 0.005
    bias: 0.04
  latency:
    observation_s: 0.02
    setpoint_s: 0.02
    jitter_s: 0.01
  loss: 0.01
