# Zhang et al., Sensors 2026 (lightweight YOLOv8n + C2f-FasterBlock + SE for apple detection in
# active perception): every C2f -> C2f-Faster (see yolov8-faster.yaml) and one SE block (reduction
# 16) on the SPPF output, the layer where the backbone's deepest features enter the neck and feed
# all three scales. The paper does not give its exact SE placement; its 1,983,068-param model is
# not reproducible from its text. This placement gives yolov8n nc=1: see README (params / GFLOPs
# table).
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
  - [-1, 1, SE, [16]] # 10 channel attention on the SPPF output

head:
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 3, C2fFaster, [512]] # 13
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 3, C2fFaster, [256]] # 16 (P3/8)
  - [-1, 1, Conv, [256, 3, 2]]
  - [[-1, 13], 1, Concat, [1]] # cat head P4
  - [-1, 3, C2fFaster, [512]] # 19 (P4/16)
  - [-1, 1, Conv, [512, 3, 2]]
  - [[-1, 10], 1, Concat, [1]] # cat head P5
  - [-1, 3, C2fFaster, [1024]] # 22 (P5/32)
  - [[16, 19, 22], 1, Detect, [nc]] # Detect(P3, P4, P5)
