"""Topic contract, parameter helpers and MCAP bag recorder for the piezo stage suite."""
