# The 21 swimmer roles at the Plug-in Gait / CGM landmarks most gait labs use (Vicon Plug-in
# Gait reference guide; Davis et al. 1991; CGM2, Leboeuf et al. 2019). Same labels, segments,
# bones and triangles as swimmer21 (the labeller's roles), placed where a PiG lab puts them:
#   LWAIST/RWAIST  LASI/RASI: anterior superior iliac spines (front of the pelvis)
#   SPINE          midpoint of LPSI/RPSI (posterior superior iliac spines), or the SACR marker
#   LHIP/RHIP      LTHAP/RTHAP or the greater trochanter: top of the lateral thigh (labs use
#                  either, 100-150 mm apart: placed between them, with a wider placement
#                  spread; THAP may sit on a short wand, 0-60 mm)
#   LKNEE/RKNEE    LKNE/RKNE: lateral femoral epicondyle
#   LCALF/RCALF    LTIB/RTIB: lateral shank, half way down to its lower third, on the skin or
#                  on a wand (0-80 mm off the skin; height and side vary by lab: wider
#                  placement, and along_mm: 40 mm above to 110 mm below mid-shank, per side)
#   LANKLE/RANKLE  LANK/RANK: lateral malleolus
#   LHEAD/RHEAD    LFHD/RFHD: front head, either side of the forehead (about 80 mm apart)
#   LSHO/RSHO      LSHO/RSHO: acromio-clavicular joint
#   CHST           CLAV: jugular notch;  STOM  STRN: xiphoid process
#   LELBOW/RELBOW  LELB/RELB: lateral humeral epicondyle
#   LHAND/RHAND    LWRA/RWRA: wrist bar, thumb side (radial styloid)
# Positions: T-pose of a 1.75 m adult, mm, +x forward, +y left, +z up, origin on the floor
# between the feet, as swimmer21. Landmark heights are Winter's (2009) stature fractions
# (ASIS 0.575 of stature less the iliac crest offset, acromion 0.818, jugular notch 0.818,
# xiphoid 0.72, greater trochanter 0.53, knee 0.285, malleolus 0.039); pelvis breadth and
# depth from the CGM's mean inter-ASIS distance (about 240 mm) and ASIS-PSIS depth (about
# 160 mm for an adult).
name: pig21
reference_height_mm: 1750
anthropometry: "Winter 2009 stature fractions; Plug-in Gait / CGM landmarks; de Leva 1996 segment lengths"
checkpoint: pig21.pt  # beside this file, else the one shipped in qtm_live/models/
segments:
  - {name: head, rigid: true}
  - {name: thorax, rigid: false}        # CLAV/STRN on the sternum, shoulders move on it
  - {name: pelvis, rigid: true}         # PSIS midpoint and the two ASIS: bony, rigid
  - {name: left_upper_arm, rigid: true}
  - {name: right_upper_arm, rigid: true}
  - {name: left_hand, rigid: true}
  - {name: right_hand, rigid: true}
  - {name: left_thigh, rigid: true}
  - {name: right_thigh, rigid: true}
  - {name: left_shank, rigid: true}
  - {name: right_shank, rigid: true}
markers:
  - {name: LHEAD,  segment: head,            side: left,   color: "#e8504a", tpose: [85, 40, 1625]}
  - {name: RHEAD,  segment: head,            side: right,  color: "#4ac85a", tpose: [85, -40, 1625]}
  - {name: LSHO,   segment: thorax,          side: left,   color: "#e8704a", tpose: [0, 180, 1432]}
  - {name: RSHO,   segment: thorax,          side: right,  color: "#4ac87a", tpose: [0, -180, 1432]}
  - {name: CHST,   segment: thorax,          side: centre, color: "#4a8ce8", tpose: [70, 0, 1430]}
  - {name: STOM,   segment: thorax,          side: centre, color: "#4aace8", tpose: [115, 0, 1260]}
  - {name: SPINE,  segment: pelvis,          side: centre, color: "#c84ae8", tpose: [-110, 0, 1030]}
  - {name: LWAIST, segment: pelvis,          side: left,   color: "#e84a9a", tpose: [55, 120, 1010]}
  - {name: RWAIST, segment: pelvis,          side: right,  color: "#4ae8c8", tpose: [55, -120, 1010]}
  - {name: LHIP,   segment: left_thigh,      side: left,   color: "#e8904a", tpose: [10, 160, 830], placement_sd_mm: 30, standoff_mm: [0, 60]}
  - {name: RHIP,   segment: right_thigh,     side: right,  color: "#4ac89a", tpose: [10, -160, 830], placement_sd_mm: 30, standoff_mm: [0, 60]}
  - {name: LKNEE,  segment: left_thigh,      side: left,   color: "#e8b04a", tpose: [0, 140, 498]}
  - {name: RKNEE,  segment: right_thigh,     side: right,  color: "#4ac8ba", tpose: [0, -140, 498]}
  - {name: LCALF,  segment: left_shank,      side: left,   color: "#e8c84a", tpose: [10, 135, 300], placement_sd_mm: 25, standoff_mm: [0, 80], along_mm: [-40, 110]}
  - {name: RCALF,  segment: right_shank,     side: right,  color: "#4abac8", tpose: [10, -135, 300], placement_sd_mm: 25, standoff_mm: [0, 80], along_mm: [-40, 110]}
  - {name: LANKLE, segment: left_shank,      side: left,   color: "#d8d84a", tpose: [-10, 135, 72]}
  - {name: RANKLE, segment: right_shank,     side: right,  color: "#4a9ac8", tpose: [-10, -135, 72]}
  - {name: LELBOW, segment: left_upper_arm,  side: left,   color: "#c8604a", tpose: [-15, 510, 1440]}
  - {name: RELBOW, segment: right_upper_arm, side: right,  color: "#4aa85a", tpose: [-15, -510, 1440]}
  - {name: LHAND,  segment: left_hand,       side: left,   color: "#a8404a", tpose: [20, 762, 1425]}
  - {name: RHAND,  segment: right_hand,      side: right,  color: "#3a884a", tpose: [20, -762, 1425]}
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
  - [LELBOW, LHAND]
  - [RELBOW, RHAND]
# Triangles whose angles the geometric checks compare (thesis tables 4-2 to 4-11).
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
