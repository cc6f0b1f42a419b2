# YOLOv8n-seg with amodal masks (fruitnet): the yolov8-seg.yaml graph whose Segment head predicts,
# per fruit, a visible mask and an amodal (full-extent) mask from two coefficient branches over
# the same 32 prototypes: ORCNN's idea (Follmann et al., WACV 2019; used for fruit sizing by
# Gene-Mola et al. 2023) in a YOLO head, so occlusion = 1 - |visible| / |amodal| comes straight
# from the network. Trains on labels/ (visible polygons) plus labels_amodal/ (amodal polygons).
# The amodal branch (cv5) adds 160,224 parameters: yolov8n-seg-amodal nc=1 3,424,035 (vs 3,263,811).
nc: 80
scales: # [depth, width, max_channels]
  n: [0.33, 0.25, 1024]
  s: [0.33, 0.50, 1024]

backbone:
  # [from, repeats, module, args]
  - [-1, 1, Conv, [64, 3, 2]] # 0-P1/2
  - [-1, 1, Conv, [128, 3, 2]] # 1-P2/4
  - [-1, 3, C2f, [128, True]]
  - [-1, 1, Conv, [256, 3, 2]] # 3-P3/8
  - [-1, 6, C2f, [256, True]]
  - [-1, 1, Conv, [512, 3, 2]] # 5-P4/16
  - [-1, 6, C2f, [512, True]]
  - [-1, 1, Conv, [1024, 3, 2]] # 7-P5/32
  - [-1, 3, C2f, [1024, True]]
  - [-1, 1, SPPF, [1024, 5]] # 9

head:
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 3, C2f, [512]] # 12
  - [-1, 1, nn.Upsample, [None, 2, nearest]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 3, C2f, [256]] # 15 (P3/8)
  - [-1, 1, Conv, [256, 3, 2]]
  - [[-1, 12], 1, Concat, [1]] # cat head P4
  - [-1, 3, C2f, [512]] # 18 (P4/16)
  - [-1, 1, Conv, [512, 3, 2]]
  - [[-1, 9], 1, Concat, [1]] # cat head P5
  - [-1, 3, C2f, [1024]] # 21 (P5/32)
  - [[15, 18, 21], 1, Segment, [nc, 32, 256, True]] # Segment(P3, P4, P5): nm 32, npr 256 (x width)
