# Class (b) as in the paper's simulation: n = 5, robots on points 2 and 5, point 1 hangs free.
# Flat outputs p1 and p3 (Result 2).  Start near the paper's initial state; the outputs move
# 0.5 m along y with a quintic polynomial in 60 s.
name: b_paper
cable:
  points: 5
  mass: 0.005
  rest_length: 0.49
  stiffness: 4.0
  damping: 0.003
robots:
  - {name: cf1, point: 2, mass: 0.032, thrust_max: 0.62, thrust_min: 0.05}
  - {name: cf2, point: 5, mass: 0.032, thrust_max: 0.62, thrust_min: 0.05}
task:
  duration: 60.0
  start:
    robots: {cf1: [0.6, 0.0, 1.2], cf2: [1.4, 0.0, 1.2]}
  path: {type: polynomial, displacement: [0.0, 0.5, 0.0]}
constraints:
  tension_min: 0.001
  floor: 0.0
  robot_separation_min: 0.3
