float f() {
  return undefined_name;
}
