"""Studies of a choice: each measures one setting of the method or a protocol."""
