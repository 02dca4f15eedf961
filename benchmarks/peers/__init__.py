"""The render peers of benchmarks/peers_render.py: Mitsuba 3, Cycles (bpy) and LuxCore
(pyluxcore), each driven in a subprocess of its own (protocol.py) under the Python that has
it installed, from our parsed scene (conversion.py); quality.py reads error curves."""
