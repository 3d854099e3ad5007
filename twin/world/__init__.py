"""The MuJoCo twin world: rover MJCF, scene composition, ORCA pedestrians and the step API (TwinWorld)."""
