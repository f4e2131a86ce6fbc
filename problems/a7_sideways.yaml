# Class (a): an anchored 7-point cable with robots on points 4 and 7, carried 0.5 m sideways in
# 6 s.  The flat outputs p1 (next to the anchor) and p5 need derivatives up to order 12.  The
# straight line between the outputs' rest positions passes closer to the anchor than the
# anchor segment's rest length (it goes slack): the planner starts from the rest shapes along
# the robots' straight motion instead (the quasi-static guess).
name: a7_sideways
cable:
  points: 7
  mass: 0.004
  rest_length: 0.15
  stiffness: 10.0
  damping: 0.002
  anchor: {position: [0, 0, 0], rest_length: 0.15, stiffness: 10.0}
robots:
  - {name: r4, point: 4, mass: 0.032, thrust_max: 0.6, thrust_min: 0.05}
  - {name: r7, point: 7, mass: 0.032, thrust_max: 0.6, thrust_min: 0.05}
task:
  duration: 6.0
  start:
    robots: {r4: [0.35, -0.25, 0.45], r7: [0.75, -0.25, 0.6]}
  goal:
    robots: {r4: [0.35, 0.25, 0.45], r7: [0.75, 0.25, 0.6]}
constraints:
  tension_min: 0.001
  floor: 0.0
  robot_separation_min: 0.2
