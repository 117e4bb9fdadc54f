"""Errors of the bag layer; all are ValueErrors naming the bag, topic or schema at fault."""
from __future__ import annotations


class BagError(ValueError):
    """A bag cannot be written or read as asked."""


class BagExistsError(BagError, FileExistsError):
    """The bag folder exists already; bags are never overwritten."""


class EmptyBagError(BagError):
    """A folder holds no MCAP file, or the file holds no complete message."""


class ForeignSchemaError(BagError):
    """A topic carries a type, or a type a definition, other than this package's."""


class MissingTopicError(BagError):
    """A topic needed to rebuild episodes is not in the bag."""


class MixedRunsError(BagError):
    """The bags hold episodes of several learning runs and no run was chosen."""
