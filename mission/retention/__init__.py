"""How long mission records are kept: which expire (``expiry``, pure) and pruning them
(``pruning``: delete or archive, their digests kept in the state first; docs/records.md)."""
