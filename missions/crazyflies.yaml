# A lab's drones in Crazyswarm2's own format (crazyflie/config/crazyflies.yaml, fileversion 3), as a lab
# that already flies Crazyswarm2 keeps them. missions/lab-crazyswarm.yaml takes its drones from this file
# unchanged (`drones: {crazyswarm: crazyflies.yaml}`): cfflock reads `robots:` (enabled, uri,
# initial_position, type) with `robot_types:` defaults and ignores the keys it does not use (firmware
# parameters, logging, motion capture, `all:`). Disabled robots are left out: this file flies 8 drones.
fileversion: 3

robots:
  cf01:
    enabled: true
    uri: radio://0/80/2M/E7E7E7E701
    initial_position: [-0.5, -0.5, 0.0]
    type: cf21
  cf02:
    enabled: true
    uri: radio://0/80/2M/E7E7E7E702
    initial_position: [0.0, -0.5, 0.0]
    type: cf21
  cf03:
    enabled: true
    uri: radio://0/80/2M/E7E7E7E703
    initial_position: [0.5, -0.5, 0.0]
    type: cf21
  cf04:
    enabled: true
    uri: radio://1/90/2M/E7E7E7E704
    initial_position: [-0.5, 0.0, 0.0]
    type: cf21
  cf05:
    enabled: false             # in for repair: stays on the shelf, cfflock leaves it out
    uri: radio://1/90/2M/E7E7E7E705
    initial_position: [0.0, 0.0, 0.0]
    type: cf21
  cf06:
    enabled: true
    uri: radio://1/90/2M/E7E7E7E706
    initial_position: [0.5, 0.0, 0.0]
    type: cf21
  cf07:
    enabled: true
    uri: radio://2/100/2M/E7E7E7E707
    initial_position: [-0.5, 0.5, 0.0]
    type: cf21_lps
  cf08:
    enabled: true
    uri: radio://2/100/2M/E7E7E7E708
    initial_position: [0.0, 0.5, 0.0]
    type: cf21_lps
  cf09:
    enabled: true
    uri: radio://2/100/2M/E7E7E7E709
    initial_position: [0.5, 0.5, 0.0]
    type: cf21_lps

robot_types:
  cf21:
    motion_capture:
      tracking: "librigidbodytracker"
      marker: default_single_marker
      dynamics: default
    big_quad: false
    battery:
      voltage_warning: 3.8  # V
      voltage_critical: 3.7 # V
  cf21_lps:                  # Loco-Positioning: no motion capture
    motion_capture:
      enabled: false
    big_quad: false
    battery:
      voltage_warning: 3.8
      voltage_critical: 3.7

all:
  firmware_logging:
    enabled: true
    default_topics:
      pose:
        frequency: 10 # Hz
  firmware_params:
    commander:
      enHighLevel: 1
    stabilizer:
      estimator: 2 # kalman
      controller: 1 # PID
  reference_frame: "world"
  broadcasts:
    num_repeats: 15
    delay_between_repeats_ms: 1
