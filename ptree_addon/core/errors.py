"""The core's one exception family."""


class PTreeError(ValueError):
    """Bad input to, or an impossible request of, a probability tree.

    A ``ValueError`` so callers that already catch those keep working; the message always names
    the offending value and, where there is one, the way out.
    """
