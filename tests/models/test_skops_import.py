"""skops.io imported without torch, and nothing it trusts or saves lost by it (fresh processes)."""

from __future__ import annotations

import json
import subprocess
import sys

TRUSTED = "import skops.io._trusted_types as t; print(json.dumps(sorted(t.SKLEARN_ESTIMATOR_TYPE_NAMES)))"


def _python(code: str) -> str:
    command = [sys.executable, "-c", code]
    done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip().splitlines()[-1]


def test_skops_io_comes_without_torch_with_the_same_trusted_types_and_the_shim_importable_after():
    ours = _python(
        "import sys, json\n"
        "from tirelake.models import skops_io\n"
        "sio = skops_io()\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        "assert 'sklearn.externals.array_api_compat.torch' not in sys.modules  # no placeholder left\n"
        "assert skops_io() is sio and sys.modules['skops.io'] is sio\n"
        "import sklearn.externals.array_api_compat.torch as shim  # the real one, on demand\n"
        "assert hasattr(shim, 'asarray') and 'torch' in sys.modules\n" + TRUSTED
    )
    plain = _python("import json, skops.io\n" + TRUSTED)
    assert json.loads(ours) == json.loads(plain) and len(json.loads(ours)) > 100


def test_a_model_saved_and_loaded_through_it_predicts_the_same(tmp_path):
    out = _python(
        "import sys, numpy as np\n"
        "from tirelake.models import SKOPS_TRUSTED_TYPES, make_estimator, skops_io\n"
        "from tirelake.models.synthetic import synthetic_revolutions\n"
        "from tirelake.models import dataset_for\n"
        "ds = dataset_for(synthetic_revolutions('tiny', seed=1), 'Fz', 'rf')\n"
        "model = make_estimator('rf', {'n_estimators': 5}, dataset=ds).fit(ds.X, ds.y)\n"
        "sio = skops_io()\n"
        f"sio.dump(model, {str(tmp_path / 'm.skops')!r})\n"
        f"back = sio.load({str(tmp_path / 'm.skops')!r}, trusted=SKOPS_TRUSTED_TYPES)\n"
        "assert np.array_equal(back.predict(ds.X), model.predict(ds.X))\n"
        "print('torch' in sys.modules)"
    )
    assert out == "False"
