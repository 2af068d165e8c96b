"""Affordance label values shared by the whole project (robot camera label maps)."""

BACKGROUND = 0
CONTAIN = 1
WRAP_GRASP = 2
HANDLE_GRASP = 3

AFFORDANCE_NAMES = ("background", "contain", "wrap-grasp", "handle-grasp")
NUM_AFFORDANCES = len(AFFORDANCE_NAMES)

# Colours (RGB) used for overlays: contain blue, wrap-grasp green, handle-grasp red.
AFFORDANCE_COLORS = ((0, 0, 0), (40, 90, 255), (40, 200, 60), (240, 40, 40))
