"""Planning and synthesis core of PLACE: numpy and scipy only, never bpy or mathutils."""
