float bar() { return 2.0; }
