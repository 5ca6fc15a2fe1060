# Paper scenario with 3 obstacles (Brandstaetter et al. 2022, "Multi-Agent Spatial Predictive Control with
# Application to Drone Flocking", Sec. IV-A; the timeline, start grids and obstacle centres are those of the
# authors' mission node and launch files, github.com/oddest-prime/CrazyS@33b8bb4): the triangle path
# (0,0,2) -> (0,5,2) -> (5,0,2), metric window 19-85 s, flock size 4 | 9 | 15 | 30 (--drones N).
mission:
  name: paper_obs3
  description: "SPC paper simulation scenario, 3 obstacles"
  source: "Brandstaetter et al. 2022, Sec. IV-A; oddest-prime/CrazyS@33b8bb4 (the authors' mission node)"

flock:
  size: 9
  uri_template: "sim://{i}"
  id_template: "cf{i:02d}"
  hover_z: 2.0
  z_alternate: 0.2
  jitter: 0.15
  layouts:                    # ground spawn grid and hover (start) grid per flock size
    4:  {spawn: {columns: 2, spacing: 1.0, origin: [-0.5, -0.5]}, hover: {columns: 2, spacing: 0.5, origin: [-0.5, -0.5]}}
    9:  {spawn: {columns: 3, spacing: 0.5, origin: [-0.5, -0.5]}, hover: {columns: 3, spacing: 0.5, origin: [-0.5, -0.5]}}
    15: {spawn: {columns: 5, spacing: 0.5, origin: [0.0, 0.0]},   hover: {columns: 5, spacing: 0.6, origin: [0.0, 0.0]}}
    30: {spawn: {columns: 5, spacing: 0.5, origin: [0.0, -2.0]},  hover: {columns: 5, spacing: 0.5, origin: [0.0, -2.0]}}

controller:
  type: spc                   # or pfc
  preset: auto                # follows sim.llc: A (eps 0.06, N* 5, k 0.007) or B (N* 3, k 0.005)
  rate_hz: 50

radio:
  setpoints: stream            # the paper's LLC models follow position set-points (docs/mock.md)
  log_rate_hz: 50

timeline:
  - {t: 0.0,  action: takeoff, height: 2.0, duration: 4.0}
  - {t: 5.0,  action: goto_start, duration: 2.5}
  - {t: 8.0,  action: enable_controller}
  - {t: 9.0,  action: set_target, target: [0.0, 0.0, 2.0]}
  - {t: 19.0, action: metrics_start}
  - {t: 29.0, action: set_target, target: [0.0, 5.0, 2.0]}
  - {t: 59.0, action: set_target, target: [5.0, 0.0, 2.0]}
  - {t: 85.0, action: metrics_stop}
  - {t: 89.0, action: land, duration: 4.0}

obstacles:
  - {x: 2.0, y: 1.5, radius: 0.15}
  - {x: 3.5, y: 3.5, radius: 0.15}
  - {x: 0.0, y: 3.0, radius: 0.15}

geofence:                     # starts, path, obstacles and a 2 m flock radius: a fence for the mock only
  min: [-3.5, -4.0, 0.0]
  max: [7.5, 7.5, 4.0]
  margin: 0.2
  outside_tolerance: 0.3
  on_breach: land_drone

safety:
  watchdog: true              # as the published grid was flown (docs/results.md); labs fly without it
  r_safety: 0.06
  comp_thr: 4.0
  max_step: 3.0               # wide: must not change SPC's or PFC's normal behaviour
  link_timeout_s: 0.3

sim:
  llc: A                      # A | B
  seed: 0
  noise: {mode: paper, sigma: 0.10, clip_sigma: 5, hold_s: 0.0}
  latency: {observation_s: 0.0, setpoint_s: 0.0, jitter_s: 0.0}
  loss: 0.0
