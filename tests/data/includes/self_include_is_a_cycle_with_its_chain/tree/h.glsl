#include "t.comp"
