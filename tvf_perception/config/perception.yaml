# Perception settings shared by the sim bridge and the real-robot nodes.
#
# Background filter (paper, real robot): a fused heightmap cell lower than min_height_m
# above the table, or whose HSV value (max of R, G, B, 0..255) is below min_value, is
# background and gets colour 0 and height 0. The height threshold sits below the 5 mm
# stand tiles, so stands survive it. min_value 0 keeps every colour: raise it on the real
# table to drop dark shadows (tvf_perception.fusion.load_background_filter reads this).
background_filter:
  min_height_m: 0.0025
  min_value: 0.0
