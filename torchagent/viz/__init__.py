"""Playback, rendering, ParaView export and plots of run files (needs the ``viz`` extra).

The simulation core never imports this package; PyVista is imported only when a command or
function here needs it, and a missing extra or a missing off-screen GL gives a clear message.
"""
