"""Private helpers shared by the parts of seqpgm (not public API)."""
