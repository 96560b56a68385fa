# Plant overlay for Section 4.1: drag=true, added_mass=true, buoyancy=false (gravity on).
/**/plant:
  ros__parameters:
    drag: true
    added_mass: true
    buoyancy: false
