# Locomotion state machine over the DeepMimic humanoid3d clips (see kinematic/state_machine.py).
# Clips it needs: humanoid3d_walk, humanoid3d_run, walker_walk_forward, walker_turn_left0,
# walker_turn_right0 (there is no idle clip: the slowest state is walking).

# The input vector, in this order (index = position). The random generator draws a value input
# uniformly in [low, high] and presses a flag with `probability`, every command_interval seconds.
inputs:
  - {name: speed, low: 0.5, high: 3.0}        # m/s
  - {name: direction, low: -1.0, high: 1.0}   # rad, relative to the reference's heading
  - {name: sprint, kind: flag, probability: 0.2}
  - {name: style, kind: flag, probability: 0.3}
command_interval: [1.0, 4.0]
velocity: {speed: speed, direction: direction}   # desired_velocity reads these inputs
flags: [sprint, style]                           # what the observation's two flags hold
start: random                                    # reset: random leaf and frame; "entry": the root entry

machine:
  entry: ground
  states:
    turn_left: {clip: walker_turn_left0, loop: false}    # one turn, then back to the ground machine
    turn_right: {clip: walker_turn_right0, loop: false}
  machines:
    ground:
      entry:                                  # conditional entry first, the default last
        - {to: run, conditions: ["speed > 1.8"]}
        - {to: walk}
      states:
        walk: {clip: humanoid3d_walk}
        run: {clip: humanoid3d_run}
        stylish_walk: {clip: walker_walk_forward}
      transitions:
        - {from: walk, to: run, conditions: ["speed > 1.8"], duration: 0.3, offset: sync}
        - {from: walk, to: run, conditions: [sprint], duration: 0.3, offset: sync}
        - {from: run, to: walk, conditions: ["speed < 1.5", "not sprint"], duration: 0.3, offset: sync}
        - {from: walk, to: stylish_walk, conditions: [style], duration: 0.4}
        - {from: stylish_walk, to: walk, conditions: ["not style"], duration: 0.4}
        - {from: stylish_walk, to: run, conditions: ["speed > 1.8"], duration: 0.3}
  transitions:
    # From any state of the ground machine; these outrank the ground machine's own transitions.
    - {from: ground, to: turn_left, conditions: ["direction > 0.5"], duration: 0.25}
    - {from: ground, to: turn_right, conditions: ["direction < -0.5"], duration: 0.25}
    - {from: turn_left, to: ground, exit_time: 0.9, duration: 0.25}
    - {from: turn_right, to: ground, exit_time: 0.9, duration: 0.25}
