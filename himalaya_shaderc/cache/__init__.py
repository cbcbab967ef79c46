"""The content-hash cache.

``key`` (the key), ``entry`` (what a ``.meta`` and ``.spv`` are), ``layout``
(every path inside a cache folder), ``files`` (atomic writes, digests),
``disk`` and ``remote_tier`` (the tiers), ``compiler``
(CachedShaderCompiler), ``manage`` (stats, trim, clear, verify) and
``remote/`` (the backends). Import from the module that owns a name; this
package imports none of them, so importing one never imports the rest.
"""
