//! The six standard parameter services (`rcl_interfaces`) and `/parameter_events`.
//!
//! ros2-client's built-in services describe every parameter as "description missing"
//! and know no ranges, so the node serves them itself from its [`ParamTable`]: `ros2
//! param describe` shows the real descriptions and ranges, and every set is checked by
//! the table and then by the node's [`ParamEffects`] (e.g. a prior file that does not
//! load is refused with its reason and the old prior stays).

use crate::ros::params::{ParamTable, Settings};
use ros2_client::builtin_interfaces::Time;
use ros2_client::parameters::raw;
use ros2_client::qos::{History, Reliability, WhenFull};
use ros2_client::rcl_interfaces::*;
use ros2_client::service::Server;
use ros2_client::{CreateResult, Name, Node, ParameterValue, Publisher, QosProfile, ServiceMapping, ServiceTypeName};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;

/// What a parameter change does beyond storing the value.
pub trait ParamEffects: Send + Sync + 'static {
    /// Applies `name = value` (already checked by the table); `next` are the settings
    /// with the change. An error refuses the change and leaves everything as it was.
    /// Runs on a blocking thread: it may load files or wait for the worker.
    fn apply(&self, name: &str, value: &ParameterValue, next: &Settings) -> Result<(), String>;
}

/// The parameter state shared by the services and the node's tasks.
pub struct SharedParams {
    table: Mutex<ParamTable>,
    settings: RwLock<Settings>,
}

impl SharedParams {
    /// Wraps a table filled from the params file and overrides.
    pub fn new(table: ParamTable) -> Arc<SharedParams> {
        let settings = RwLock::new(table.settings());
        Arc::new(SharedParams { table: Mutex::new(table), settings })
    }

    /// The current settings (a copy; cheap enough per frame).
    pub fn settings(&self) -> Settings {
        self.settings.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    fn table(&self) -> std::sync::MutexGuard<'_, ParamTable> {
        self.table.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Checks, applies and stores assignments one after the other (the table lock is
    /// held throughout so that two service calls cannot interleave).
    pub fn set_many(&self, params: &[(String, ParameterValue)], effects: &dyn ParamEffects, atomic: bool) -> Vec<Result<(), String>> {
        let mut table = self.table();
        if atomic {
            let mut trial = table.clone();
            for (n, v) in params {
                if let Err(e) = trial.set(n, v.clone()) {
                    return vec![Err(e)];
                }
            }
        }
        let mut results = Vec::with_capacity(params.len());
        for (name, value) in params {
            let mut next = table.clone();
            let r = next.set(name, value.clone()).and_then(|()| {
                let settings = next.settings();
                effects.apply(name, value, &settings)?;
                *self.settings.write().unwrap_or_else(|e| e.into_inner()) = settings;
                Ok(())
            });
            if r.is_ok() {
                *table = next;
            } else if atomic {
                return vec![r];
            }
            results.push(r);
        }
        if atomic {
            vec![Ok(())]
        } else {
            results
        }
    }
}

fn service_qos() -> QosProfile {
    // rmw's services default: reliable, volatile, keep last 10.
    QosProfile::subscription_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::Wait(Duration::from_millis(100)) })
        .history(History::KeepLast { depth: 10 })
}

/// The servers and the events publisher of one node.
pub struct ParamServer {
    fq_name: String,
    get: Server<GetParametersRequest, GetParametersResponse>,
    types: Server<GetParameterTypesRequest, GetParameterTypesResponse>,
    set: Server<SetParametersRequest, SetParametersResponse>,
    set_atomic: Server<SetParametersRequest, SetParametersAtomicallyResponse>,
    list: Server<ListParametersRequest, ListParametersResponse>,
    describe: Server<DescribeParametersRequest, DescribeParametersResponse>,
    events: Publisher<raw::ParameterEvent>,
}

impl ParamServer {
    /// Creates the services `<node>/get_parameters` … `<node>/describe_parameters`
    /// (enhanced service mapping, as ros2-client's own) and the events publisher.
    pub fn new(node: &mut Node, events_topic: &ros2_client::dds::rustdds::Topic) -> CreateResult<ParamServer> {
        let fq_name = node.fully_qualified_name();
        let qos = service_qos();
        let name = |s: &str| Name::new(&fq_name, s).expect("service names from a valid node name are valid");
        let ty = |s: &str| ServiceTypeName::new("rcl_interfaces", s);
        let m = ServiceMapping::Enhanced;
        Ok(ParamServer {
            get: node.create_server(m, &name("get_parameters"), &ty("GetParameters"), qos.clone(), qos.clone())?,
            types: node.create_server(m, &name("get_parameter_types"), &ty("GetParameterTypes"), qos.clone(), qos.clone())?,
            set: node.create_server(m, &name("set_parameters"), &ty("SetParameters"), qos.clone(), qos.clone())?,
            set_atomic: node.create_server(m, &name("set_parameters_atomically"), &ty("SetParametersAtomically"), qos.clone(), qos.clone())?,
            list: node.create_server(m, &name("list_parameters"), &ty("ListParameters"), qos.clone(), qos.clone())?,
            describe: node.create_server(m, &name("describe_parameters"), &ty("DescribeParameters"), qos.clone(), qos)?,
            events: node.create_publisher(events_topic, None)?,
            fq_name,
        })
    }

    fn publish_changes(&self, changed: Vec<raw::Parameter>) {
        if changed.is_empty() {
            return;
        }
        let event = raw::ParameterEvent {
            stamp: Time::now(),
            node: self.fq_name.clone(),
            new_parameters: vec![],
            changed_parameters: changed,
            deleted_parameters: vec![],
        };
        if let Err(e) = self.events.publish(event) {
            tracing::warn!("cannot publish a parameter event: {e:?}");
        }
    }

    /// Answers requests until the task is dropped.
    pub async fn serve(self, params: Arc<SharedParams>, effects: Arc<dyn ParamEffects>) {
        loop {
            tokio::select! {
                r = self.get.async_receive_request() => if let Ok((id, req)) = r {
                    let values = {
                        let t = params.table();
                        req.names.iter().map(|n| t.get(n).cloned().unwrap_or(ParameterValue::NotSet).into()).collect()
                    };
                    self.respond(&self.get, id, GetParametersResponse { values }).await;
                },
                r = self.types.async_receive_request() => if let Ok((id, req)) = r {
                    let values = {
                        let t = params.table();
                        req.names.iter().map(|n| t.type_code(n)).collect()
                    };
                    self.respond(&self.types, id, GetParameterTypesResponse { values }).await;
                },
                r = self.list.async_receive_request() => if let Ok((id, req)) = r {
                    let names = { params.table().names() };
                    let result = list(&names, &req.prefixes, req.depth);
                    self.respond(&self.list, id, ListParametersResponse { result }).await;
                },
                r = self.describe.async_receive_request() => if let Ok((id, req)) = r {
                    let values = {
                        let t = params.table();
                        req.names.iter().map(|n| t.describe(n)).collect()
                    };
                    self.respond(&self.describe, id, DescribeParametersResponse { values }).await;
                },
                r = self.set.async_receive_request() => if let Ok((id, req)) = r {
                    let (results, changed) = self.run_set(&params, &effects, req, false).await;
                    self.respond(&self.set, id, SetParametersResponse { results }).await;
                    self.publish_changes(changed);
                },
                r = self.set_atomic.async_receive_request() => if let Ok((id, req)) = r {
                    let (mut results, changed) = self.run_set(&params, &effects, req, true).await;
                    let result = results.pop().unwrap_or(raw::SetParametersResult { successful: true, reason: String::new() });
                    self.respond(&self.set_atomic, id, SetParametersAtomicallyResponse { result }).await;
                    self.publish_changes(changed);
                },
            }
        }
    }

    async fn run_set(
        &self,
        params: &Arc<SharedParams>,
        effects: &Arc<dyn ParamEffects>,
        req: SetParametersRequest,
        atomic: bool,
    ) -> (Vec<raw::SetParametersResult>, Vec<raw::Parameter>) {
        let assignments: Vec<(String, ParameterValue)> =
            req.parameter.iter().cloned().map(|p| (p.name, ParameterValue::from(p.value))).collect();
        let (p, e, a) = (params.clone(), effects.clone(), assignments.clone());
        // Applying may load files or wait for the worker's current batch: off the async threads.
        let outcome = tokio::task::spawn_blocking(move || p.set_many(&a, e.as_ref(), atomic))
            .await
            .unwrap_or_else(|e| vec![Err(format!("internal error while setting: {e}"))]);
        let ok_all = outcome.iter().all(|r| r.is_ok());
        let changed: Vec<raw::Parameter> = if atomic {
            if ok_all { req.parameter.clone() } else { vec![] }
        } else {
            req.parameter.iter().zip(&outcome).filter(|(_, r)| r.is_ok()).map(|(p, _)| p.clone()).collect()
        };
        for ((name, _), r) in assignments.iter().zip(&outcome) {
            match r {
                Ok(()) => tracing::info!("parameter {name} set"),
                Err(reason) => tracing::warn!("parameter {name} refused: {reason}"),
            }
        }
        let results = outcome.into_iter().map(raw::SetParametersResult::from).collect();
        (results, changed)
    }

    async fn respond<Req, Resp>(&self, server: &Server<Req, Resp>, id: ros2_client::RmwRequestId, resp: Resp)
    where
        Req: ros2_client::Message + 'static,
        Resp: ros2_client::Message + 'static,
    {
        if let Err(e) = server.async_send_response(id, resp).await {
            tracing::warn!("cannot send a parameter service response: {e:?}");
        }
    }
}

/// `ListParameters` with rclcpp's semantics: with no prefixes, names with fewer than
/// `depth` dots (0 = any); otherwise names equal to or under a prefix.
fn list(names: &[String], prefixes: &[String], depth: u64) -> ListParametersResult {
    let within = |s: &str| depth == 0 || (s.matches('.').count() as u64) < depth;
    let mut out = ListParametersResult { names: vec![], prefixes: vec![] };
    for name in names {
        let hit = if prefixes.is_empty() {
            within(name)
        } else {
            prefixes.iter().any(|p| {
                name == p || name.strip_prefix(p.as_str()).and_then(|r| r.strip_prefix('.')).is_some_and(within)
            })
        };
        if hit {
            out.names.push(name.clone());
            if let Some((ns, _)) = name.rsplit_once('.') {
                if !out.prefixes.iter().any(|p| p == ns) {
                    out.prefixes.push(ns.to_string());
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    struct RefusePriors;
    impl ParamEffects for RefusePriors {
        fn apply(&self, name: &str, _: &ParameterValue, _: &Settings) -> Result<(), String> {
            if name.starts_with("priors.") { Err("cannot read it".into()) } else { Ok(()) }
        }
    }

    #[test]
    fn sets_go_through_table_then_effects() {
        let p = SharedParams::new(ParamTable::new());
        let r = p.set_many(
            &[
                ("iterations".into(), ParameterValue::Integer(2)),
                ("priors.mug".into(), ParameterValue::String("/nope.ply".into())),
                ("iterations".into(), ParameterValue::Integer(99)),
            ],
            &RefusePriors,
            false,
        );
        assert!(r[0].is_ok());
        assert_eq!(r[1], Err("cannot read it".into()));
        assert!(r[2].is_err());
        let s = p.settings();
        assert_eq!(s.iterations, 2);
        assert_eq!(s.priors[&crate::geometry::Category::Mug], std::path::PathBuf::from("config/priors/mug.ply"));
        // Atomic: one bad value refuses all.
        let r = p.set_many(
            &[("iterations".into(), ParameterValue::Integer(3)), ("iterations".into(), ParameterValue::Integer(0))],
            &RefusePriors,
            true,
        );
        assert!(r[0].is_err());
        assert_eq!(p.settings().iterations, 2);
    }

    #[test]
    fn lists_like_rclcpp() {
        let names: Vec<String> = ["a", "priors.mug", "priors.can", "x.y.z"].iter().map(|s| s.to_string()).collect();
        assert_eq!(list(&names, &[], 1).names, vec!["a"]);
        let r = list(&names, &["priors".into()], 0);
        assert_eq!(r.names, vec!["priors.mug", "priors.can"]);
        assert_eq!(r.prefixes, vec!["priors"]);
    }
}
