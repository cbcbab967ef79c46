float fa() { return 1.0; }
