# Class (a1) as in the paper's simulation: a 3-point cable anchored to the ground, one
# Crazyflie on the last point, the output p1 (next to the anchor) on a circle of radius
# 0.46 m at 0.08 Hz (one revolution, 12.5 s), starting and ending at rest.
name: a1_circle
cable:
  points: 3
  mass: 0.004
  rest_length: 0.35
  stiffness: 8.0
  damping: 0.002
  anchor: {position: [0, 0, 0], rest_length: 0.62, stiffness: 1.5}
robots:
  - {name: cf1, point: 3, mass: 0.032, inertia: [1.66e-5, 1.66e-5, 2.93e-5], thrust_max: 0.62, thrust_min: 0.05, tilt_max_deg: 40}
task:
  duration: 12.5
  start:
    points: {1: [0.46, 0.0, 0.5]}
  path: {type: circle, radius: 0.46, frequency: 0.08, axis: z}
constraints:
  tension_min: 0.001
  floor: 0.0
