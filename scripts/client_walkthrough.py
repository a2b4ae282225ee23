"""The README's walkthrough through a client generated from the served
OpenAPI document (openapi-python-client): create a robot, a session on the
thesis grid, upload the readings, estimate, replan, export, read the
session back. Exits non-zero on the first thing that does not work.

    python client_walkthrough.py BASE_URL TOKEN THESIS_JSON

Run by scripts/generated_client.sh, which generates the client first.
"""

import json
import math
import sys

from recal_client import AuthenticatedClient
from recal_client.api.exports import export_estimate, export_replan
from recal_client.api.robots import robots_create, robots_get_one, robots_list
from recal_client.api.sessions import (
    estimate,
    get_estimate,
    list_estimates,
    measurements,
    replan_session,
    sessions_create,
    sessions_get_one,
)
from recal_client.models import (
    BatchResponse,
    CreateSession,
    EstimateList,
    EstimateRequest,
    TransformEstimate,
    MeasurementBatch,
    ReplanRequest,
    ReplanResponse,
    RobotList,
    RobotModel,
    RobotOut,
    SessionOut,
    TransformFormatDto,
    TrajectoryFormatDto,
)


def ok(response, status, kind, what):
    if response.status_code != status or not isinstance(response.parsed, kind):
        sys.exit(f"{what}: HTTP {response.status_code}, {type(response.parsed).__name__}: {response.content[:400]!r}")
    return response.parsed


def main():
    base, token, thesis_path = sys.argv[1:4]
    thesis = json.load(open(thesis_path))
    client = AuthenticatedClient(base_url=base, token=token, raise_on_unexpected_status=False)

    # 1. a robot: the thesis model, stored under a name of our own
    model = dict(thesis["robot"], name="walkthrough zebra")
    robot = ok(robots_create.sync_detailed(client=client, body=RobotModel.from_dict(model)), 201, RobotOut, "create robot")
    again = ok(robots_get_one.sync_detailed(robot.id, client=client), 200, RobotOut, "get robot")
    assert [j.d for j in again.joints] == [j["d"] for j in model["joints"]], "the DH d of the robot read back"
    listed = ok(robots_list.sync_detailed(client=client), 200, RobotList, "list robots")
    assert robot.id in [r.id for r in listed.robots], "the new robot is listed"

    # 2. a session on the thesis grid with that robot
    session = ok(
        sessions_create.sync_detailed(
            client=client,
            body=CreateSession.from_dict(
                {"robot": robot.id, "method": "internal", "label": "generated client", "grid": thesis["grid"]}
            ),
        ),
        201,
        SessionOut,
        "create session",
    )

    # 3. the robot at E_b1 touches each grid point: its readings
    samples = [{"point": i, "joints": q} for i, q in enumerate(thesis["joints_current"])]
    batch = ok(
        measurements.sync_detailed(
            session.id,
            client=client,
            body=MeasurementBatch.from_dict({"frame": "current", "samples": samples}),
            idempotency_key="walkthrough-1",
        ),
        201,
        BatchResponse,
        "upload readings",
    )
    assert batch.pairs == len(samples), f"pairs {batch.pairs}"

    # 4. the estimate of T_bb1 against the thesis' truth
    est = ok(estimate.sync_detailed(session.id, client=client, body=EstimateRequest.from_dict({})), 200, TransformEstimate, "estimate")
    truth = thesis["truth"]["position"]
    err = math.dist(est.transform.position, truth)
    assert err < 1e-6, f"estimate position error {err} mm"
    assert est.accepted, "accepted without criteria"

    # 5. a replan of a short joint trajectory
    rep = ok(
        replan_session.sync_detailed(
            session.id,
            client=client,
            body=ReplanRequest.from_dict(
                {"trajectory": {"dt": 0.01, "joints": [[0, 0.5, -0.5, 0, 0, 0], [0.01, 0.5, -0.5, 0, 0, 0]]}, "gain": 50.0}
            ),
        ),
        200,
        ReplanResponse,
        "replan",
    )
    assert len(rep.joints) == 2 and rep.estimate == est.id

    # 6. exports
    listed = ok(list_estimates.sync_detailed(session.id, client=client), 200, EstimateList, "list estimates")
    assert listed.estimates[0].id == est.id
    stored = ok(get_estimate.sync_detailed(session.id, est.id, client=client), 200, TransformEstimate, "get estimate")
    assert stored.transform.position == est.transform.position
    abb = export_estimate.sync_detailed(session.id, est.id, client=client, format_=TransformFormatDto.ABB)
    if abb.status_code != 200 or b"PERS wobjdata recal_wobj" not in abb.content:
        sys.exit(f"export abb: HTTP {abb.status_code} {abb.content[:200]!r}")
    csv = export_replan.sync_detailed(session.id, rep.id, client=client, format_=TrajectoryFormatDto.CSV)
    if csv.status_code != 200 or not csv.content.startswith(b"t,q1,"):
        sys.exit(f"export csv: HTTP {csv.status_code} {csv.content[:200]!r}")

    # 7. the session read back: its robot model, latest estimate and replan
    got = ok(sessions_get_one.sync_detailed(session.id, client=client), 200, SessionOut, "get session")
    assert got.measurements.pairs == len(samples)
    assert [j.d for j in got.robot.joints] == [j["d"] for j in model["joints"]]
    assert [r.id for r in got.replans] == [rep.id]
    print(f"client walkthrough: ok (robot {robot.id}, session {session.id}, estimate {est.id}, replan {rep.id})")


if __name__ == "__main__":
    main()
