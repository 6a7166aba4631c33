"""The engagement state machine: engage at HIGH, release after the hold only when the way back is clear."""

from daa_service.alerting import ThreatLevel
from daa_service.engagement import Engagement, EngagementEvent, Phase


def test_engagement_from_high_until_no_high_for_hold():
    e = Engagement(hold_s=2.0)
    assert e.update(0.0, ThreatLevel.LOW) is None and not e.engaged
    assert e.update(1.0, ThreatLevel.HIGH) is EngagementEvent.ENGAGE and e.phase is Phase.AVOIDING
    assert e.update(2.0, ThreatLevel.LOW) is None and e.engaged
    assert e.update(3.0, ThreatLevel.HIGH) is None  # HIGH again: the hold restarts
    assert e.update(4.0, ThreatLevel.LOW) is None
    assert e.update(5.9, ThreatLevel.NONE) is None
    assert e.update(6.0, ThreatLevel.LOW) is EngagementEvent.RELEASE and not e.engaged  # LOW is no hold
    assert e.phase is Phase.IDLE


def test_no_release_while_the_resume_course_is_in_conflict():
    e = Engagement(hold_s=1.0)
    clear = [False]
    asked = []

    def resume_clear():
        asked.append(True)
        return clear[0]

    assert e.update(0.0, ThreatLevel.HIGH, resume_clear) is EngagementEvent.ENGAGE
    assert e.update(1.0, ThreatLevel.NONE, resume_clear) is None
    assert not asked  # only asked once the level alone would release
    assert e.update(2.0, ThreatLevel.NONE, resume_clear) is EngagementEvent.RESUME_BLOCKED
    assert e.phase is Phase.HOLDING and e.engaged
    assert e.update(3.0, ThreatLevel.NONE, resume_clear) is None  # said once
    assert e.update(4.0, ThreatLevel.HIGH, resume_clear) is None and e.phase is Phase.AVOIDING
    assert e.update(5.0, ThreatLevel.NONE, resume_clear) is None
    clear[0] = True
    assert e.update(6.0, ThreatLevel.NONE, resume_clear) is EngagementEvent.RELEASE and not e.engaged


def test_reset_forgets_the_engagement():
    e = Engagement(hold_s=1.0)
    e.update(0.0, ThreatLevel.HIGH)
    e.reset()
    assert not e.engaged and e.update(0.5, ThreatLevel.NONE) is None


def test_holding_ends_at_the_hold_limit_with_a_release_of_its_own():
    """Traffic that never clears the way back does not keep the vehicle off its mission for ever."""
    e = Engagement(hold_s=1.0, hold_limit_s=30.0)
    e.update(0.0, ThreatLevel.HIGH)
    assert e.update(1.0, ThreatLevel.LOW, lambda: False) is None
    assert e.update(2.0, ThreatLevel.LOW, lambda: False) is EngagementEvent.RESUME_BLOCKED
    assert e.update(31.9, ThreatLevel.LOW, lambda: False) is None and e.phase is Phase.HOLDING
    assert e.update(32.0, ThreatLevel.LOW, lambda: False) is EngagementEvent.HOLD_LIMIT and not e.engaged


def test_a_high_threat_while_holding_starts_the_hold_limit_again():
    e = Engagement(hold_s=1.0, hold_limit_s=30.0)
    e.update(0.0, ThreatLevel.HIGH)
    e.update(1.0, ThreatLevel.LOW, lambda: False)
    e.update(2.0, ThreatLevel.LOW, lambda: False)  # holding from 2 s
    e.update(20.0, ThreatLevel.HIGH)  # avoiding again
    e.update(21.0, ThreatLevel.LOW, lambda: False)
    assert e.update(22.0, ThreatLevel.LOW, lambda: False) is EngagementEvent.RESUME_BLOCKED  # from 22 s
    assert e.update(40.0, ThreatLevel.LOW, lambda: False) is None and e.engaged
    assert e.update(52.0, ThreatLevel.LOW, lambda: False) is EngagementEvent.HOLD_LIMIT
