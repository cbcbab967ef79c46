"""Only what pyproject.toml cannot say: the compiled cffi bindings."""
from setuptools import setup

setup(cffi_modules=["himalaya_shaderc/compile/native/ffibuild.py:ffibuilder"])
