# Plant overlay for Section 4.1: drag=false, added_mass=false, buoyancy=true (gravity on).
/**/plant:
  ros__parameters:
    drag: false
    added_mass: false
    buoyancy: true
