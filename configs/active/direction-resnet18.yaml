# Direction (next-best-view) model, light and trainable: ResNet-18 at 128 px, the default of
# train_direction. Seed 000's head (GAP -> 3 fully connected layers -> 9) on a CPU-sized backbone
# trained end to end: no ImageNet weights are needed (--pretrained PATH takes torchvision's
# resnet18-f37072fd.pth if you have it). benchmarks/direction_compare.py compares the others.
# Input: the target crop (fruitnet.active.crop.target_crop), RGB in [0, 1].
task: direction
imgsz: 128           # input side (px)
crop_scale: 3.0      # crop side / the fruit box's longer side (at least 64 px)
label_scale_mm: 30.0 # trained on label / 30 mm (one grid step); predictions in mm
steps: 3             # outputs: (x, y, z) of the next 3 steps

backbone:
  - [-1, 1, TorchvisionBackbone, {arch: resnet18, pretrained: null, frozen: false}]  # 0 [B,512,4,4]
head:
  - [-1, 1, GlobalAvgPool, []]                                  # 1 [B, 512]
  - [-1, 1, DirectionHead, {hidden: [256, 128], out_features: 9}]  # 2 [B, 9]
