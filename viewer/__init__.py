"""`imavatar-view`: an interactive and headless viewer for morphable head avatars.

Modules, each importing only the ones before it:
  bake                                the mesh view's albedo and normal maps, baked from an implicit
                                      surface over UV charts (imavatar/export/uv.py)
  params, camera, geometry, shading   slider state by name, orbit camera in the data's
                                      convention, mesh helpers, the mesh view's lightings (fixed
                                      lights, the learned SH light, none)
  sequence, distribution              flame_params.json playback; training histograms
  reference_raster                    slow CPU reference rasteriser (test oracle; the ground-truth
                                      source's labelled stand-in for the implicit view)
  source, render_worker, checkpoint   where an avatar comes from: the ground-truth head or a
                                      trained checkpoint (its implicit renders in a child process);
                                      checkpoint.open_source turns the command line's SRC into one
  gpu_renderer                        the one GPU render path, into an offscreen framebuffer
                                      (its programs in shaders/, loaded by imavatar/gl.py)
  implicit                            progressive off-thread implicit renders (state machine)
  output                              screenshots, recordings, posed-mesh export
  headless                            the EGL surface
  drive_thread, drive_headless        a face driving the avatar (imavatar/drive) off the render loop;
                                      every frame of a video, headless
  drive_process                       the window's driver in a process of its own (no shared
                                      interpreter lock with the render loop)
  drive_options                       --drive's flags (shared with `imavatar drive`)
  widgets, drive_panel, ui            the panel's helpers, its Drive section, the whole panel
  window, app                         the GLFW window and the command line
"""
