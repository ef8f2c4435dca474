"""What a schema is like and whether it is right: its parallelism on fewer processors, its
summary (counts, emerged and paper levels), and Pinocchio's dynamics to check it against.
It imports only `zendyn.schema`'s own modules."""
