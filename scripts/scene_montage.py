"""Draws the depth image and the four masks of the first scenes of a scenes artifact as one
PNG, for a person to look at: python scripts/scene_montage.py STORE/scenes/KEY/scenes/train-00000.parquet OUT.png"""
import sys

import numpy as np
import pyarrow.parquet as pq
from PIL import Image

table = pq.read_table(sys.argv[1])
rows = min(4, table.num_rows)
tiles = []
for i in range(rows):
    w = table["image_width"][i].as_py()
    h = table["image_height"][i].as_py()
    depth = np.array(table["depth_m"][i].as_py(), dtype=np.float32).reshape(h, w)
    d = (depth - depth.min()) / max(1e-6, depth.max() - depth.min())
    row = [np.uint8(255 * (1 - d))]
    for m in ["mask_goal", "mask_stick", "mask_stick_end1", "mask_stick_end2"]:
        row.append(np.uint8(255 * np.array(table[m][i].as_py(), dtype=np.uint8).reshape(h, w)))
    tiles.append(np.concatenate([np.pad(t, 1, constant_values=128) for t in row], axis=1))
img = Image.fromarray(np.concatenate(tiles, axis=0)).resize((5 * 66 * 3, rows * 66 * 3), Image.NEAREST)
img.save(sys.argv[2])
print("scenes:", [(table["goal_x_m"][i].as_py(), table["goal_y_m"][i].as_py()) for i in range(rows)])
