"""Registration of the plugins (render/plugins.py): once per variant, again after a variant change."""
import mitsuba as mi

from mitsuba_hintegral.render import plugins


def test_plugins_are_registered_once_per_variant(monkeypatch):
    """register() registers each plugin with Mitsuba once per variant: a second call (and the
    calls after import, which registered them already) registers nothing."""
    calls = []
    for fn in ("register_bsdf", "register_emitter", "register_integrator"):
        monkeypatch.setattr(mi, fn, lambda name, ctor, _fn=fn: calls.append((_fn, name)))
    assert plugins.register() is True and plugins.register() is True
    assert calls == []  # registered when mitsuba_hintegral was imported
    monkeypatch.setattr(plugins, "_registered", set())  # as if this variant were new
    assert plugins.register() is True
    assert sorted(calls) == [("register_bsdf", "ttphong"), ("register_emitter", "ttarea"),
                             ("register_integrator", "hintegral")]
    assert plugins.register() is True and len(calls) == 3  # no second registration
    assert mi.variant() in plugins._registered


def test_registration_survives_and_plugins_load():
    assert plugins.register() is True and mi.variant() in plugins._registered
    assert mi.load_dict({"type": "ttphong"}).class_name()  # still loadable
