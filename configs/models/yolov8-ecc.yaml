# Zhuang et al., Horticulturae 2026 (YOLOv8s-ECC, tomato fruit + calyx pose): YOLOv8 with three
# attention types.
#  - ECA (adaptive 1-D kernel) after every down-sampling Conv of the backbone (layers 1, 3, 6, 9, 12),
#    "after each scale-changing layer";
#  - CoordAtt (reduction 32) at the end of the backbone, before SPPF (layer 14);
#  - CBAM (reduction 16, 7x7 spatial kernel) right after each up-sample + Concat of the neck
#    (layers 18 and 22), "immediately after up sampling deep features and concatenating them".
# Default scale s, the paper's base; classes tomato, calyx.
nc: 2
scale: s
scales: # [depth, width, max_channels]
  n: [0.33, 0.25, 1024]
  s: [0.33, 0.50, 1024]

backbone:
  - [-1, 1, Conv, [64, 3, 2]] # 0-P1/2
  - [-1, 1, ECA, []] # 1
  - [-1, 1, Conv, [128, 3, 2]] # 2-P2/4
  - [-1, 1, ECA, []] # 3
  - [-1, 3, C2f, [128, True]] # 4
  - [-1, 1, Conv, [256, 3, 2]] # 5-P3/8
  - [-1, 1, ECA, []] # 6
  - [-1, 6, C2f, [256, True]] # 7
  - [-1, 1, Conv, [512, 3, 2]] # 8-P4/16
  - [-1, 1, ECA, []] # 9
  - [-1, 6, C2f, [512, True]] # 10
  - [-1, 1, Conv, [1024, 3, 2]] # 11-P5/32
  - [-1, 1, ECA, []] # 12
  - [-1, 3, C2f, [1024, True]] # 13
  - [-1, 1, CoordAtt, [32]] # 14
  - [-1, 1, SPPF, [1024, 5]] # 15

head:
  - [-1, 1, nn.Upsample, [None, 2, nearest]] # 16
  - [[-1, 10], 1, Concat, [1]] # 17 cat backbone P4
  - [-1, 1, CBAM, [16, 7]] # 18
  - [-1, 3, C2f, [512]] # 19
  - [-1, 1, nn.Upsample, [None, 2, nearest]] # 20
  - [[-1, 7], 1, Concat, [1]] # 21 cat backbone P3
  - [-1, 1, CBAM, [16, 7]] # 22
  - [-1, 3, C2f, [256]] # 23 (P3/8)
  - [-1, 1, Conv, [256, 3, 2]] # 24
  - [[-1, 19], 1, Concat, [1]] # 25 cat head P4
  - [-1, 3, C2f, [512]] # 26 (P4/16)
  - [-1, 1, Conv, [512, 3, 2]] # 27
  - [[-1, 15], 1, Concat, [1]] # 28 cat head P5
  - [-1, 3, C2f, [1024]] # 29 (P5/32)
  - [[23, 26, 29], 1, Detect, [nc]] # 30 Detect(P3, P4, P5)
