"""The synthetic task-grasp world: part-labelled objects, grasps, cameras, rendering, scenes."""
