"""Tests for deepfepe.geometry (a package so that the shared helpers in conftest can be imported)."""
