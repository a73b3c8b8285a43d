"""Scene stage: lights, materials, Mitsuba plugins and scene loading."""
