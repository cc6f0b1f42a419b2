# Ablation member of Zhang et al., Sensors 2026 (lightweight YOLOv8n for apple active perception):
# YOLOv8 with every C2f replaced by C2f-Faster (C2f skeleton whose bottlenecks are FasterNet
# FasterBlocks: PConv 3x3 on 1/4 of the channels + two 1x1 convs, residual). Same graph and
# indices as yolov8.yaml.
#   yolov8n nc=80: 2,452,000 params; nc=1: 2,305,843 params
nc: 80
scales: # [depth, width, max_channels]
  n: [0.33, 0.25, 1024]
  s: [0.33, 0.50, 1024]

backbone:
  # [from, repeats, module, args]
  - [-1, 1, Conv, [64, 3, 2]] # 0-P1/2
  - [-1, 1, Conv, [128, 3, 2]] # 1-P2/4
  - [-1, 3, C2fFaster, [128, True]]
  - [-1, 1, Conv, [256, 3, 2]] # 3-P3/8
  - [-1, 6, C2fFaster, [256, True]]
  - [-1, 1, Conv, [512, 3, 2]] # 5-P4/16
  - [-1, 6, C2fFaster, [512, True]]
  - [-1, 1, Conv, [1024, 3, 2]] # 7-P5/32
  - [-1, 3, C2fFaster, [1024, True]]
  - [-1, 1, SPPF, [1024, 5]] # 9

head:
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 3, C2fFaster, [512]] # 12
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 3, C2fFaster, [256]] # 15 (P3/8)
  - [-1, 1, Conv, [256, 3, 2]]
  - [[-1, 12], 1, Concat, [1]] # cat head P4
  - [-1, 3, C2fFaster, [512]] # 18 (P4/16)
  - [-1, 1, Conv, [512, 3, 2]]
  - [[-1, 9], 1, Concat, [1]] # cat head P5
  - [-1, 3, C2fFaster, [1024]] # 21 (P5/32)
  - [[15, 18, 21], 1, Detect, [nc]] # Detect(P3, P4, P5)
