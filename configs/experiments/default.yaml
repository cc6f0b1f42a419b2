# The default experiment, the README's main job: YOLOv8n at 320² for 20 epochs on the embedded
# synthetic orchard dataset (CPU).
#   fruitnet train default.yaml            (= python tools/train.py configs/experiments/default.yaml)
# Everything not stated here is a default (configs/defaults.yaml); every run saves the fully
# resolved config next to its weights.
augment:
  close_mosaic: 5     # mosaic off for the last 5 of the 20 epochs (the default 10 suits longer runs)
