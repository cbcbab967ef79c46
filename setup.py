"""Only what pyproject.toml cannot say: the compiled cffi bindings."""
from setuptools import setup

# The extension uses only the limited API (cffi builds it so: _native.abi3.so), so the
# wheel is tagged abi3 from the oldest Python that project.requires-python allows.
setup(cffi_modules=["himalaya_shaderc/compile/native/ffibuild.py:ffibuilder"],
      options={"bdist_wheel": {"py_limited_api": "cp311"}})
