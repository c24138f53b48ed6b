"""Infrastructure shared by every layer and owned by none: JAX compiler options, the
persistent compilation cache and the in-process cache of ahead-of-time compiled functions,
atomic file writes, OpenEXR input and output, PNG previews and the sRGB transfer function,
the colour convention (Rec. 709 luminance), enumerations whose members carry a message
(`common.message_enum`), and the console commands' exit (`common.entry`).

It imports no other package of the project.
"""
