# Seed 001's "YOLO VX" (Mei et al., Agriculture 2025, 15, 1508, sec. 3): YOLOX with the CSPDarknet
# backbone's CSP layers replaced by YOLO11's C3k2 and YOLO11's SPPF -> C2PSA tail at P5 (the
# paper credits C3k2, SPPF and C2PSA); the PAFPN neck and the decoupled YOLOX head (SimOTA) stay
# YOLOX's. The paper gives no layer table: YOLOX's widths, one C3k2 per backbone CSP layer with
# YOLO11n's repeats (2) and inner blocks (bottlenecks at P2/P3, C3k at P4/P5). Scales as
# yolox.yaml (nano: depth-wise BaseConv, neck CSPLayers and head; C3k2 has no depth-wise form).
#   params / GFLOPs (640): nano 1,373,407 / 3.20 (nc 80), 1,358,002 (nc 1);
#   tiny 5,525,415 / 14.86, 5,502,426; s 9,800,415 / 26.03, 9,769,842
nc: 80
scales: # [depth, width, max_channels]
  nano: [0.33, 0.25, 1024]
  tiny: [0.33, 0.375, 1024]
  s: [0.33, 0.50, 1024]

backbone:
  - [-1, 1, Focus, [64, 3]] # 0-P1/2
  - [-1, 1, BaseConv, [128, 3, 2]] # 1-P2/4
  - [-1, 2, C3k2, [128, False]]
  - [-1, 1, BaseConv, [256, 3, 2]] # 3-P3/8
  - [-1, 2, C3k2, [256, False]]
  - [-1, 1, BaseConv, [512, 3, 2]] # 5-P4/16
  - [-1, 2, C3k2, [512, True]]
  - [-1, 1, BaseConv, [1024, 3, 2]] # 7-P5/32
  - [-1, 2, C3k2, [1024, True]]
  - [-1, 1, SPPF, [1024, 5]] # 9
  - [-1, 2, C2PSA, [1024]] # 10

head: # YOLOX's PAFPN, then the decoupled head
  - [-1, 1, Conv, [512, 1, 1]] # 11
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 3, CSPLayer, [512, False]] # 14
  - [-1, 1, Conv, [256, 1, 1]] # 15
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 3, CSPLayer, [256, False]] # 18 (P3/8)
  - [-1, 1, BaseConv, [256, 3, 2]]
  - [[-1, 15], 1, Concat, [1]] # cat head P4
  - [-1, 3, CSPLayer, [512, False]] # 21 (P4/16)
  - [-1, 1, BaseConv, [512, 3, 2]]
  - [[-1, 11], 1, Concat, [1]] # cat head P5
  - [-1, 3, CSPLayer, [1024, False]] # 24 (P5/32)
  - [[18, 21, 24], 1, YOLOXHead, [nc, 256]] # YOLOXHead(P3, P4, P5)
