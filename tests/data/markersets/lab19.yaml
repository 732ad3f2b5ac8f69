# A test lab's marker set: the swimmer roles without the hands (19 markers), waists moved
# forward 40 mm. Used to check that a third marker set trains and labels end to end.
name: lab19
reference_height_mm: 1750
anthropometry: "Winter 2009 stature fractions; de Leva 1996 segment lengths (male)"
segments:
  - {name: head, rigid: true}
  - {name: thorax, rigid: false}        # STOM sits on the abdomen and moves a little
  - {name: pelvis, rigid: true}         # SPINE/LWAIST/RWAIST: the most rigid triangle (4.3.3.1)
  - {name: left_upper_arm, rigid: true}
  - {name: right_upper_arm, rigid: true}
  - {name: left_thigh, rigid: true}
  - {name: right_thigh, rigid: true}
  - {name: left_shank, rigid: true}
  - {name: right_shank, rigid: true}
markers:
  - {name: LHEAD,  segment: head,            side: left,   color: "#e8504a", tpose: [55, 68, 1640]}
  - {name: RHEAD,  segment: head,            side: right,  color: "#4ac85a", tpose: [55, -68, 1640]}
  - {name: LSHO,   segment: thorax,          side: left,   color: "#e8704a", tpose: [0, 195, 1432]}
  - {name: RSHO,   segment: thorax,          side: right,  color: "#4ac87a", tpose: [0, -195, 1432]}
  - {name: CHST,   segment: thorax,          side: centre, color: "#4a8ce8", tpose: [105, 0, 1340]}
  - {name: STOM,   segment: thorax,          side: centre, color: "#4aace8", tpose: [120, 0, 1110]}
  - {name: SPINE,  segment: pelvis,          side: centre, color: "#c84ae8", tpose: [-105, 0, 1000]}
  - {name: LWAIST, segment: pelvis,          side: left,   color: "#e84a9a", tpose: [40, 145, 1040]}
  - {name: RWAIST, segment: pelvis,          side: right,  color: "#4ae8c8", tpose: [40, -145, 1040]}
  - {name: LHIP,   segment: left_thigh,      side: left,   color: "#e8904a", tpose: [0, 172, 928]}
  - {name: RHIP,   segment: right_thigh,     side: right,  color: "#4ac89a", tpose: [0, -172, 928]}
  - {name: LKNEE,  segment: left_thigh,      side: left,   color: "#e8b04a", tpose: [0, 135, 500]}
  - {name: RKNEE,  segment: right_thigh,     side: right,  color: "#4ac8ba", tpose: [0, -135, 500]}
  - {name: LCALF,  segment: left_shank,      side: left,   color: "#e8c84a", tpose: [-25, 128, 340]}
  - {name: RCALF,  segment: right_shank,     side: right,  color: "#4abac8", tpose: [-25, -128, 340]}
  - {name: LANKLE, segment: left_shank,      side: left,   color: "#d8d84a", tpose: [-15, 122, 70]}
  - {name: RANKLE, segment: right_shank,     side: right,  color: "#4a9ac8", tpose: [-15, -122, 70]}
  - {name: LELBOW, segment: left_upper_arm,  side: left,   color: "#c8604a", tpose: [-10, 520, 1425]}
  - {name: RELBOW, segment: right_upper_arm, side: right,  color: "#4aa85a", tpose: [-10, -520, 1425]}
bones:
  - [LHEAD, RHEAD]
  - [LHEAD, LSHO]
  - [RHEAD, RSHO]
  - [LSHO, RSHO]
  - [LSHO, CHST]
  - [RSHO, CHST]
  - [CHST, STOM]
  - [STOM, LWAIST]
  - [STOM, RWAIST]
  - [LWAIST, RWAIST]
  - [SPINE, LWAIST]
  - [SPINE, RWAIST]
  - [LWAIST, LHIP]
  - [RWAIST, RHIP]
  - [LHIP, LKNEE]
  - [RHIP, RKNEE]
  - [LKNEE, LCALF]
  - [RKNEE, RCALF]
  - [LCALF, LANKLE]
  - [RCALF, RANKLE]
  - [LSHO, LELBOW]
  - [RSHO, RELBOW]
triangles:
  - [SPINE, LWAIST, RWAIST]
  - [SPINE, LSHO, RSHO]
  - [LSHO, RSHO, CHST]
  - [SPINE, STOM, CHST]
  - [LWAIST, LHIP, LKNEE]
  - [RWAIST, RHIP, RKNEE]
  - [LKNEE, LCALF, LANKLE]
  - [RKNEE, RCALF, RANKLE]
  - [LSHO, LHEAD, RHEAD]
  - [RSHO, RHEAD, LHEAD]
