"""Every module of the package imports: catches a name removed in one module and still imported by another."""
import importlib
import pkgutil

import pytest

import bifocal_reid_ros

MODULES = sorted(m.name for m in pkgutil.walk_packages(bifocal_reid_ros.__path__, "bifocal_reid_ros."))


def test_the_package_has_modules():
    assert len(MODULES) > 50


@pytest.mark.parametrize("name", MODULES)
def test_module_imports(name):
    importlib.import_module(name)
