"""QoS of every tdec topic, chosen per topic and shared by all nodes so publishers and subscribers match.

The README's topic table lists the same choices.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Training depends on observations, actions and rewards: reliable KEEP_ALL, so a sample stays in the
# writer until every reader acknowledged it. Measured here with a reader slowed to 2 ms/message:
# KEEP_LAST depth 1000 lost 1980 of 3000 messages, KEEP_ALL lost none (and did not block the writer).
TRAINING_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# Odometry and clock are state: a viewer wants the newest; reliable so RViz's defaults match.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Markers are latched so a viewer that connects late still draws the world.
MARKER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
STATS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
# Actor weights: the newest version is all that matters, and a late or restarted agent must get it at once.
WEIGHTS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
