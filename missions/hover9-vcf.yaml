# hover9 flown through real cflib against the virtual fleet (docs/vcf.md):
#   cfflock vcf --count 9 --mission missions/hover9-vcf.yaml &
#   cfflock fly missions/hover9-vcf.yaml
# Identical to missions/hover9.yaml apart from the name and the udp:// URIs (ports 19850-19858).
mission:
  name: hover9-vcf
  description: "3x3 take-off, flock hover, three target moves inside the fence, land (about a minute)"
  source: "hardware parameters of Brandstaetter et al. 2022 (eps 0.025, N* 3, global neighbourhood)"

drones:                       # Crazyswarm2 crazyflies.yaml convention: uri + initial_position (on the ground)
  - {id: cf01, uri: udp://127.0.0.1:19850, initial_position: [-0.5, -0.5, 0.0]}
  - {id: cf02, uri: udp://127.0.0.1:19851, initial_position: [ 0.0, -0.5, 0.0]}
  - {id: cf03, uri: udp://127.0.0.1:19852, initial_position: [ 0.5, -0.5, 0.0]}
  - {id: cf04, uri: udp://127.0.0.1:19853, initial_position: [-0.5,  0.0, 0.0]}
  - {id: cf05, uri: udp://127.0.0.1:19854, initial_position: [ 0.0,  0.0, 0.0]}
  - {id: cf06, uri: udp://127.0.0.1:19855, initial_position: [ 0.5,  0.0, 0.0]}
  - {id: cf07, uri: udp://127.0.0.1:19856, initial_position: [-0.5,  0.5, 0.0]}
  - {id: cf08, uri: udp://127.0.0.1:19857, initial_position: [ 0.0,  0.5, 0.0]}
  - {id: cf09, uri: udp://127.0.0.1:19858, initial_position: [ 0.5,  0.5, 0.0]}

controller:
  type: spc
  preset: hardware            # eps 0.025, N* 3, global neighbourhood
  params:
    w_obs: 12.0               # the paper's obstacle weight: the flock avoids landing or lost drones
  rate_hz: 20                 # radio budget (docs/hardware.md): 3 drones/radio x 40 packets/s each way

radio:
  setpoints: go_to             # the flock flies HL go_to moves: a drone that loses its link holds (docs/safety.md)
  go_to_s: 0.25                # the move each tick: shorter tracks tighter, with a harder feed-forward
  log_rate_hz: 20
  connect_timeout_s: 10
  positioning: tdoa3

timeline:
  - {t: 0.0,  action: takeoff, height: 1.2, duration: 3.0}
  - {t: 4.0,  action: enable_controller}
  - {t: 4.0,  action: set_target, target: [0.0, 0.0, 1.4]}
  - {t: 10.0, action: metrics_start}
  - {t: 20.0, action: set_target, target: [0.0, 1.0, 1.4]}
  - {t: 35.0, action: set_target, target: [1.0, 0.0, 1.4]}
  - {t: 50.0, action: set_target, target: [0.0, 0.0, 1.4]}
  - {t: 62.0, action: metrics_stop}
  - {t: 62.0, action: land, duration: 3.0}

geofence:                     # lab volume; keep >= 0.5 m inside the anchors' convex hull
  min: [-2.5, -2.5, 0.0]
  max: [2.5, 2.5, 2.8]
  margin: 0.2
  outside_tolerance: 0.3
  on_breach: land_drone

safety:
  watchdog: false             # no 1 s dead-man: it dropped drones for 1 s link gaps (docs/safety.md)
  r_safety: 0.06
  comp_thr: 4.0
  max_step: 0.5
  link_timeout_s: 0.3
  battery_launch_v: 3.8
  battery_land_v: 3.3
  battery_critical_v: 3.1

sim:                          # used by --mock and `cfflock sim`
  llc: A
  seed: 1
  noise: {mode: lps, sigma: 0.10, tau: 0.3, outlier_rate: 0.005, bias: 0.04}
  latency: {observation_s: 0.02, setpoint_s: 0.02, jitter_s: 0.01}
  loss: 0.01
