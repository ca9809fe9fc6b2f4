"""Benchmarks behind ``dmrac bench``; each part of the project registers its own here.

Each entry is ``name -> "module:function"``; the function takes ``quick: bool`` and returns
a flat ``dict[str, float]`` of figures (the keys the issues name, e.g. ``plant_rtf``); the
module registers those keys as ``FIGURES`` (a tuple), and ``dmrac bench`` refuses a part
that reports other keys.
"""

BENCHES: dict[str, str] = {
    "plant_physics": "dmrac.bench.plant_physics:run",
    "plant": "dmrac.bench.plant:run",
    "adaptive": "dmrac.bench.adaptive:run",
    "companion": "dmrac.bench.companion:run",
    "sitl_fixture": "dmrac.bench.sitl_fixture:run",
    "companion_memory": "dmrac.bench.memory:run",
    "companion_flood": "dmrac.bench.flood:run",
}
