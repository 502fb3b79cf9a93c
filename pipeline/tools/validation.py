"""`sylva validate`: USD's built-in validators plus every Sylva validator plugin."""
from __future__ import annotations

from dataclasses import dataclass

from sylva import registry


@dataclass(frozen=True)
class Problem:
    """One finding: where (a prim or property path, or a layer), what, and by whom."""

    path: str
    message: str
    validator: str
    severity: str = "error"   # error | warning

    def __str__(self) -> str:
        return f"{self.severity.upper():7s} {self.path}: {self.message} [{self.validator}]"


def usd_builtin(stage) -> list[Problem]:
    """Run every validator UsdValidation's registry knows, on the whole stage."""
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    context = UsdValidation.ValidationContext(validators)
    problems = []
    for err in context.Validate(stage):
        if err.HasNoError():
            continue
        sites = []
        for site in err.GetSites():
            if site.IsProperty():
                sites.append(str(site.GetProperty().GetPath()))
            elif site.IsPrim():
                sites.append(str(site.GetPrim().GetPath()))
            elif site.GetLayer():
                sites.append(site.GetLayer().identifier)
        kind = err.GetType()
        severity = "error" if kind == UsdValidation.ValidationErrorType.Error else "warning"
        name = err.GetValidator().GetMetadata().name if err.GetValidator() else err.GetName()
        problems.append(Problem(", ".join(sites) or "<stage>", err.GetMessage(), str(name), severity))
    return problems


def validate(stage) -> list[Problem]:
    """All problems of a stage: USD's validators, then each Sylva validator plugin."""
    from sylva.scene.scene_index import usd_diagnostics

    with usd_diagnostics():        # USD's validators also print what they report: said once, below
        problems = usd_builtin(stage)
    for name in registry.names("validator"):
        module = registry.load(name, "validator")
        problems.extend(module.validate(stage))
    return problems
