float fl() { return 2.0; }
