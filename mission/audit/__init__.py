"""A mission's record and its audit: what is written into the MCAP record (``log``, with the
scene Foxglove draws, ``scene``) and the audit that re-plans from the record's own inputs and
checks what the robots did against it (``check``).

Below the service (which records through ``log``) and the views, above the results and the
planning.
"""
