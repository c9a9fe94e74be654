# Scenario class 3 (paper section 7.1.3): ten landmarks plus the target, no
# other obstacles. The target's label is raised so the camera sees it over the
# boxes standing in the line of sight (the robot must tilt the camera up).
name: class3_landmarks
class: 3
arena: {width: 8.0, height: 6.5}
target: 21
landmarks:
  - {code: 21, x: 7.20, y: 3.30, scale: 2.0, label_z: 1.00}   # target
  - {code: 3,  x: 2.20, y: 1.00}                              # in the line of sight from start 3
  - {code: 5,  x: 2.50, y: 3.40}                              # in the line of sight from start 0
  - {code: 6,  x: 1.95, y: 5.35}
  - {code: 9,  x: 3.80, y: 1.55}                              # in the line of sight from start 3
  - {code: 10, x: 3.65, y: 4.80}
  - {code: 12, x: 5.45, y: 1.10}
  - {code: 13, x: 4.80, y: 3.20}                              # in the line of sight from starts 0 and 1
  - {code: 17, x: 5.35, y: 5.30}
  - {code: 18, x: 6.65, y: 1.80}
  - {code: 20, x: 6.60, y: 4.75}
starts:
  - {x: 1.0, y: 3.3, theta: 0}
  - {x: 0.9, y: 2.0, theta: 15}
  - {x: 1.0, y: 4.6, theta: -15}
  - {x: 1.3, y: 0.7, theta: 30}
