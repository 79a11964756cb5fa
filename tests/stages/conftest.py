import pytest

from tests.stages.chain import Chain, build_chain


@pytest.fixture(scope="session")
def chain(tmp_path_factory) -> Chain:
    """Three synthetic 240x180 clips run once through ingest and every later stage."""
    return build_chain(tmp_path_factory.mktemp("stage_chain"))
