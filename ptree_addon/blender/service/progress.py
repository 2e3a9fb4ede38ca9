"""Blender's progress bar (``window_manager.progress_*``) for a long step, where there is a window
manager (a batch run may have none)."""


class Progress:
    """window_manager.progress_* where there is a window manager (not in every batch)."""

    def __init__(self, context):
        self.wm = getattr(context, "window_manager", None)

    def __enter__(self):
        if self.wm is not None:
            self.wm.progress_begin(0, 100)
        return self

    def __call__(self, fraction):
        if self.wm is not None:
            self.wm.progress_update(int(100 * fraction))

    def __exit__(self, *exc):
        if self.wm is not None:
            self.wm.progress_end()
        return False
