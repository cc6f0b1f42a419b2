# YOLOX (Ge et al. 2021, arXiv:2107.08430; Megvii YOLOX 0.3.0): CSPDarknet (Focus stem, CSP
# layers, SPP) + PAFPN neck + the decoupled anchor-free head, trained with SimOTA.
# Scales as the official exps: nano depth 0.33 width 0.25 with depth-wise separable convolutions
# (BaseConv, CSPLayer and YOLOXHead take depthwise=True at the scale named nano), tiny 0.33/0.375,
# s 0.33/0.50. YOLOX's SPPBottleneck (pools 5, 9, 13) is SPPF (a 5-pool three times in series:
# the same maps and convolutions); its BaseConv without the depth-wise option is Conv.
# Select a scale with scale=nano / model.scale=tiny (the names carry no scale letter).
#   params (= official YOLOX 0.3.0): nano 912,159 (nc 80) / 896,754 (nc 1); tiny 5,055,855 /
#   5,032,866; s 8,968,255 / 8,937,682
nc: 80
scales: # [depth, width, max_channels]
  nano: [0.33, 0.25, 1024]
  tiny: [0.33, 0.375, 1024]
  s: [0.33, 0.50, 1024]

backbone:
  - [-1, 1, Focus, [64, 3]] # 0-P1/2 stem
  - [-1, 1, BaseConv, [128, 3, 2]] # 1-P2/4 dark2
  - [-1, 3, CSPLayer, [128]]
  - [-1, 1, BaseConv, [256, 3, 2]] # 3-P3/8 dark3
  - [-1, 9, CSPLayer, [256]]
  - [-1, 1, BaseConv, [512, 3, 2]] # 5-P4/16 dark4
  - [-1, 9, CSPLayer, [512]]
  - [-1, 1, BaseConv, [1024, 3, 2]] # 7-P5/32 dark5
  - [-1, 1, SPPF, [1024, 5]] # SPPBottleneck
  - [-1, 3, CSPLayer, [1024, False]] # 9

head: # PAFPN, then the decoupled head
  - [-1, 1, Conv, [512, 1, 1]] # 10 lateral_conv0
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 3, CSPLayer, [512, False]] # 13 C3_p4
  - [-1, 1, Conv, [256, 1, 1]] # 14 reduce_conv1
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 3, CSPLayer, [256, False]] # 17 (P3/8) C3_p3
  - [-1, 1, BaseConv, [256, 3, 2]] # bu_conv2
  - [[-1, 14], 1, Concat, [1]] # cat head P4
  - [-1, 3, CSPLayer, [512, False]] # 20 (P4/16) C3_n3
  - [-1, 1, BaseConv, [512, 3, 2]] # bu_conv1
  - [[-1, 10], 1, Concat, [1]] # cat head P5
  - [-1, 3, CSPLayer, [1024, False]] # 23 (P5/32) C3_n4
  - [[17, 20, 23], 1, YOLOXHead, [nc, 256]] # YOLOXHead(P3, P4, P5), hidden 256 x width
