"""The arm and its dynamics: the arm file, the Pinocchio model, base parameters, the laws."""
