"""The rig, an application on the library: the virtual rig (``virtual``: the server side of the
virtual driver's socket) and its commands (``cli``: serve a virtual rig, check a device)."""
