"""Real autopilot SITL builds (PX4 SIH, ArduCopter): find, build, start and bridge them.

The project's plant emulates an autopilot; these modules run the real ones so that the
companion and the conformance suite can be held to them. Nothing of an autopilot's source
or binary is part of the project: builds live in a cache folder outside the repository
(``~/.cache/dmrac/autopilots`` or ``$DMRAC_AUTOPILOT_CACHE``) and are found through
``DMRAC_PX4_SITL`` / ``DMRAC_ARDUPILOT_SITL`` or that folder.

  builds.py   where a build is, and how to make one from a source checkout
  netns.py    a private network namespace and the UDP bridge out of it to host loopback
  launch.py   start PX4 SIH / ArduCopter inside a namespace, bridged to free loopback ports
  cli.py      ``dmrac autopilot build|run|list``
"""
