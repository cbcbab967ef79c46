float fb() { return 1.0; }
