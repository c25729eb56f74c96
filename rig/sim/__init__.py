"""The sim tier: the closed loop in one process (C law + plant library), with the bus's timing."""
