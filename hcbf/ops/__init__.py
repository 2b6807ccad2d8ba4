"""Operations runs against a whole secure stack: ``hcbf soak`` and ``hcbf chaos``."""
