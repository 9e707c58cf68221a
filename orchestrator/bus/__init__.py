"""The bus layer every process of a run uses: Zenoh sessions and their policy,
inbox and outbox, the participant (identity, liveliness, end of run), and the
wire contract (`topics`, `codec`).

Nothing here is imported eagerly: the trace tools use `topics` and `codec`
without loading Zenoh.
"""
