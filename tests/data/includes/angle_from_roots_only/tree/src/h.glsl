float f() { return 2.0; }
