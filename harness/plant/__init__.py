"""What every plant process shares: its lifecycle (``lifecycle``) and the watch over the arm (``watch``)."""
